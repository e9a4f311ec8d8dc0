"""The Warp kernels: closest point on a BVH mesh, signed, and the per-area minimum distance.

One kernel per sign method, all sharing `_write_hit`; each also writes the gradient of the
(signed) distance w.r.t. the query point, so the torch backward is one multiply.
Imported lazily through `_runtime.wp_kernels()` once Warp is initialised.
"""
from __future__ import annotations

import warp as wp

# Gradients are formed in the forward kernels; no Warp adjoint code is needed (faster compile).
wp.set_module_options({"enable_backward": False})

# Below this distance (metres) a query point counts as on the surface and the face normal stands
# in for the undefined direction (p - closest) / |p - closest|.
ON_SURFACE = wp.constant(1.0e-7)

# Radius (metres) of the first, cheap closest-point search of the penetration kernel, and the
# direction of its inside/outside ray (off the axes, so that axis-aligned meshes do not put
# edges and vertices in its way).
NEAR_SEARCH = wp.constant(0.01)
RAY_DIRECTION = wp.constant(wp.vec3(0.5773503, 0.5773313, 0.5773694))


@wp.func
def _write_hit(
    i: int,
    mesh: wp.uint64,
    p: wp.vec3,
    face: int,
    u: float,
    v: float,
    sign: float,
    signed: int,
    distance: wp.array(dtype=float),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.int32),
    far: wp.array(dtype=wp.int32),
    grad: wp.array(dtype=wp.vec3),
):
    c = wp.mesh_eval_position(mesh, face, u, v)
    n = wp.mesh_eval_face_normal(mesh, face)
    delta = p - c
    d = wp.length(delta)
    s = float(1.0)
    if signed != 0 and sign < 0.0:
        s = -1.0
    g = wp.vec3(0.0, 0.0, 0.0)
    if d > ON_SURFACE:
        g = delta * (s / d)
    elif signed != 0:
        g = n
    distance[i] = s * d
    closest[i] = c
    normal[i] = n
    face_out[i] = wp.int32(face)
    far[i] = 0
    grad[i] = g


@wp.func
def _write_far(
    i: int,
    p: wp.vec3,
    max_dist: float,
    distance: wp.array(dtype=float),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.int32),
    far: wp.array(dtype=wp.int32),
    grad: wp.array(dtype=wp.vec3),
):
    distance[i] = max_dist
    closest[i] = p
    normal[i] = wp.vec3(0.0, 0.0, 0.0)
    face_out[i] = -1
    far[i] = 1
    grad[i] = wp.vec3(0.0, 0.0, 0.0)


@wp.func
def _feature_sign(
    mesh: wp.uint64,
    face: int,
    u: float,
    v: float,
    delta: wp.vec3,
    vertex_base: int,
    face_base: int,
    vertex_normals: wp.array(dtype=wp.vec3),
    edge_normals: wp.array(dtype=wp.vec3),
):
    # Sign of (p - c) against the angle-weighted pseudo-normal of the feature holding the
    # closest point c (vertex, edge or face interior, read off the barycentrics: Warp's
    # closest-point routine returns exact zeros outside the interior region). Unlike summing
    # the normals of all faces at (nearly) the minimum distance, this stays right at points
    # equidistant from opposite walls (mid-planes of gaps, centres of symmetric objects).
    w = 1.0 - u - v
    tol = float(1.0e-6)
    n = wp.vec3(0.0, 0.0, 0.0)
    if u > 1.0 - tol:
        n = vertex_normals[vertex_base + wp.mesh_get_index(mesh, face * 3 + 0)]
    elif v > 1.0 - tol:
        n = vertex_normals[vertex_base + wp.mesh_get_index(mesh, face * 3 + 1)]
    elif w > 1.0 - tol:
        n = vertex_normals[vertex_base + wp.mesh_get_index(mesh, face * 3 + 2)]
    elif u < tol:
        n = edge_normals[(face_base + face) * 3 + 0]
    elif v < tol:
        n = edge_normals[(face_base + face) * 3 + 1]
    elif w < tol:
        n = edge_normals[(face_base + face) * 3 + 2]
    else:
        n = wp.mesh_eval_face_normal(mesh, face)
    s = float(1.0)
    if wp.dot(n, delta) < 0.0:
        s = -1.0
    return s


@wp.func
def _in_box(p: wp.vec3, lo: wp.vec3, hi: wp.vec3, margin: float):
    # an interior point deeper than `margin` lies in the box shrunk by it on every side
    return (p[0] > lo[0] + margin and p[0] < hi[0] - margin and p[1] > lo[1] + margin
            and p[1] < hi[1] - margin and p[2] > lo[2] + margin and p[2] < hi[2] - margin)


@wp.func
def _node_axis(x: float, lo: float, h: float, offset: float, n: int):
    # index of the node nearest to x along one axis (nodes at lo + (i + offset) h, i < n)
    i = int(0)
    if h > 0.0:
        i = int(wp.floor((x - lo) / h - offset + 0.5))
    return wp.clamp(i, 0, n - 1)


@wp.func
def _nearest_node(p: wp.vec3, lo: wp.vec3, h: wp.vec3, offset: wp.vec3, n: int):
    # (i, j, k) of the grid node nearest to p (the grid's layout: BatchedMeshSDF.nodes)
    return wp.vec3i(_node_axis(p[0], lo[0], h[0], offset[0], n),
                    _node_axis(p[1], lo[1], h[1], offset[1], n),
                    _node_axis(p[2], lo[2], h[2], offset[2], n))


@wp.func
def _node_distance(p: wp.vec3, ijk: wp.vec3i, lo: wp.vec3, h: wp.vec3, offset: wp.vec3):
    # |p - node (i, j, k)|
    node = lo + wp.vec3((float(ijk[0]) + offset[0]) * h[0], (float(ijk[1]) + offset[1]) * h[1],
                        (float(ijk[2]) + offset[2]) * h[2])
    return wp.length(p - node)


# Tolerance (metres) of the node grid's bounds: far above the float32 rounding of a node's
# distance and of |p - node| at object scale, far below any depth that matters.
NODE_SLACK = wp.constant(1.0e-5)


@wp.func
def _node_trilinear(p: wp.vec3, lo: wp.vec3, h: wp.vec3, offset: wp.vec3, n: int, base: int,
                    node_dist: wp.array(dtype=float), node_sign: wp.array(dtype=wp.int32)):
    # (signed distance, its gradient, ok) of the trilinear interpolant of the node grid at p;
    # ok is False where a corner's sign is unsure (0), or the grid has fewer than 2 nodes
    value = float(0.0)
    gradient = wp.vec3(0.0, 0.0, 0.0)
    if n < 2:
        return value, gradient, False
    c = wp.vec3((p[0] - lo[0]) / h[0] - offset[0], (p[1] - lo[1]) / h[1] - offset[1],
                (p[2] - lo[2]) / h[2] - offset[2])
    i0 = wp.clamp(int(wp.floor(c[0])), 0, n - 2)
    j0 = wp.clamp(int(wp.floor(c[1])), 0, n - 2)
    k0 = wp.clamp(int(wp.floor(c[2])), 0, n - 2)
    t = wp.vec3(wp.clamp(c[0] - float(i0), 0.0, 1.0), wp.clamp(c[1] - float(j0), 0.0, 1.0),
                wp.clamp(c[2] - float(k0), 0.0, 1.0))
    for corner in range(8):
        fi = float(corner // 4)
        fj = float((corner // 2) % 2)
        fk = float(corner % 2)
        k = base + ((i0 + corner // 4) * n + j0 + (corner // 2) % 2) * n + k0 + corner % 2
        sg = node_sign[k]
        if sg == 0:
            return value, gradient, False
        f = float(sg) * node_dist[k]
        # weight of this corner per axis (t or 1 - t) and its derivative (+1 or -1)
        wx = fi * t[0] + (1.0 - fi) * (1.0 - t[0])
        wy = fj * t[1] + (1.0 - fj) * (1.0 - t[1])
        wz = fk * t[2] + (1.0 - fk) * (1.0 - t[2])
        value += f * wx * wy * wz
        gradient += f * wp.vec3((2.0 * fi - 1.0) * wy * wz / h[0], wx * (2.0 * fj - 1.0) * wz / h[1],
                                wx * wy * (2.0 * fk - 1.0) / h[2])
    return value, gradient, True


@wp.kernel
def query_sign_feature(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    vertex_base: wp.array(dtype=wp.int32),
    face_base: wp.array(dtype=wp.int32),
    vertex_normals: wp.array(dtype=wp.vec3),
    edge_normals: wp.array(dtype=wp.vec3),
    distance: wp.array(dtype=float),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.int32),
    far: wp.array(dtype=wp.int32),
    grad: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    m = mesh_index[i]
    mesh = meshes[m]
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        sign = _feature_sign(mesh, q.face, q.u, q.v, p - c, vertex_base[m], face_base[m],
                             vertex_normals, edge_normals)
        _write_hit(i, mesh, p, q.face, q.u, q.v, sign, 1,
                   distance, closest, normal, face_out, far, grad)
    else:
        _write_far(i, p, max_dist, distance, closest, normal, face_out, far, grad)


@wp.kernel
def query_sign_normal(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    epsilon: float,
    distance: wp.array(dtype=float),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.int32),
    far: wp.array(dtype=wp.int32),
    grad: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    mesh = meshes[mesh_index[i]]
    p = points[i]
    q = wp.mesh_query_point_sign_normal(mesh, p, max_dist, epsilon)
    if q.result:
        _write_hit(i, mesh, p, q.face, q.u, q.v, q.sign, 1,
                   distance, closest, normal, face_out, far, grad)
    else:
        _write_far(i, p, max_dist, distance, closest, normal, face_out, far, grad)


@wp.kernel
def query_sign_winding(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    accuracy: float,
    threshold: float,
    distance: wp.array(dtype=float),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.int32),
    far: wp.array(dtype=wp.int32),
    grad: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    mesh = meshes[mesh_index[i]]
    p = points[i]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, accuracy, threshold)
    if q.result:
        _write_hit(i, mesh, p, q.face, q.u, q.v, q.sign, 1,
                   distance, closest, normal, face_out, far, grad)
    else:
        _write_far(i, p, max_dist, distance, closest, normal, face_out, far, grad)


@wp.kernel
def query_unsigned(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    distance: wp.array(dtype=float),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.int32),
    far: wp.array(dtype=wp.int32),
    grad: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    mesh = meshes[mesh_index[i]]
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        _write_hit(i, mesh, p, q.face, q.u, q.v, 1.0, 0,
                   distance, closest, normal, face_out, far, grad)
    else:
        _write_far(i, p, max_dist, distance, closest, normal, face_out, far, grad)


@wp.kernel
def query_areas(
    area_meshes: wp.array(dtype=wp.uint64),
    area_first: wp.array(dtype=wp.int32),
    area_touch: wp.array2d(dtype=wp.int32),
    area_functional: wp.array(dtype=wp.int32),
    task_index: wp.array(dtype=wp.int32),
    keypoints: wp.array2d(dtype=wp.vec3),
    max_dist: float,
    rep_max_dist: float,
    node_res: int,  # nodes per axis of each task's node grid; 0: no grid
    node_offset: wp.vec3,
    node_lo: wp.array(dtype=wp.vec3),  # per task: nodes at lo + (i + offset) * step
    node_step: wp.array(dtype=wp.vec3),
    node_base: wp.array(dtype=wp.int32),  # per area: first node in node_dist (-1: none)
    node_dist: wp.array(dtype=float),  # unsigned distance of each node to its area
    att_distance: wp.array2d(dtype=float),
    att_closest: wp.array2d(dtype=wp.vec3),
    att_area: wp.array2d(dtype=wp.int32),
    att_grad: wp.array2d(dtype=wp.vec3),
    rep_distance: wp.array2d(dtype=float),
    rep_closest: wp.array2d(dtype=wp.vec3),
    rep_area: wp.array2d(dtype=wp.int32),
    rep_grad: wp.array2d(dtype=wp.vec3),
):
    # One thread per (grasp b, part j). The attraction region of part j is the union of the
    # task's areas whose touch bit j is set; the repulsion region is the union of the other
    # functional areas. A min over per-area BVH queries is the distance to the union, and each
    # query is bounded by the best distance found so far, so later areas prune early. The
    # repulsion search may start from a smaller bound (the loss's β: beyond it the term is 0).
    # With the node grid, the distance to an area is 1-Lipschitz like any distance: with u the
    # nearest node's distance to the area and r = |p - node|, it lies in [u - r, u + r], so an
    # area that cannot beat the best so far is skipped by one read and the others are searched
    # within u + r (not the whole max_dist).
    b, j = wp.tid()
    t = task_index[b]
    p = keypoints[b, j]
    best_att = max_dist
    best_rep = rep_max_dist
    c_att = p
    c_rep = p
    a_att = int(-1)
    a_rep = int(-1)
    first = area_first[t]
    last = area_first[t + 1]
    k = int(0)
    r = float(0.0)
    if node_res > 0:
        ijk = _nearest_node(p, node_lo[t], node_step[t], node_offset, node_res)
        k = (ijk[0] * node_res + ijk[1]) * node_res + ijk[2]
        r = _node_distance(p, ijk, node_lo[t], node_step[t], node_offset)
    for a in range(first, last):
        if area_functional[a] != 0:
            attract = area_touch[a, j] != 0
            bound = best_rep
            if attract:
                bound = best_att
            if node_res > 0:
                u = node_dist[node_base[a] + k]
                if u - r > bound + NODE_SLACK:
                    continue
                bound = wp.min(bound, u + r + NODE_SLACK)
            q = wp.mesh_query_point_no_sign(area_meshes[a], p, bound)
            if q.result:
                c = wp.mesh_eval_position(area_meshes[a], q.face, q.u, q.v)
                d = wp.length(p - c)
                if attract:
                    if d < best_att or a_att < 0:
                        best_att = d
                        c_att = c
                        a_att = a - first
                else:
                    if d < best_rep or a_rep < 0:
                        best_rep = d
                        c_rep = c
                        a_rep = a - first
    att_distance[b, j] = best_att
    att_closest[b, j] = c_att
    att_area[b, j] = wp.int32(a_att)
    rep_distance[b, j] = best_rep
    rep_closest[b, j] = c_rep
    rep_area[b, j] = wp.int32(a_rep)
    g = wp.vec3(0.0, 0.0, 0.0)
    if a_att >= 0 and best_att > ON_SURFACE:
        g = (p - c_att) / best_att
    att_grad[b, j] = g
    g = wp.vec3(0.0, 0.0, 0.0)
    if a_rep >= 0 and best_rep > ON_SURFACE:
        g = (p - c_rep) / best_rep
    rep_grad[b, j] = g


@wp.func
def _write_depth(
    b: int,
    s: int,
    mesh: wp.uint64,
    p: wp.vec3,
    found: bool,
    sign: float,
    face: int,
    u: float,
    v: float,
    depth: wp.array2d(dtype=float),
    grad: wp.array2d(dtype=wp.vec3),
):
    d = float(0.0)
    g = wp.vec3(0.0, 0.0, 0.0)
    if found and sign < 0.0:
        c = wp.mesh_eval_position(mesh, face, u, v)
        d = wp.length(p - c)
        if d > ON_SURFACE:
            g = (p - c) / d
        else:
            g = -wp.mesh_eval_face_normal(mesh, face)
    depth[b, s] = d
    grad[b, s] = g


# The penetration loss needs only the depth below the surface (-sdf where sdf < 0) and its
# gradient: these kernels write 16 bytes per sample instead of a full query's 48. Each mesh's
# search radius is at most a bound on its deepest interior point (BatchedMeshSDF.inner_bound),
# so no inside point is missed while points farther outside are pruned at the BVH root.
@wp.kernel
def depth_sign_normal(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
    bounds: wp.array(dtype=float),  # per mesh: search radius of the query
    epsilon: float,
    depth: wp.array2d(dtype=float),
    grad: wp.array2d(dtype=wp.vec3),
):
    b, s = wp.tid()
    m = mesh_index[b]
    mesh = meshes[m]
    p = points[b, s]
    q = wp.mesh_query_point_sign_normal(mesh, p, bounds[m], epsilon)
    _write_depth(b, s, mesh, p, q.result, q.sign, q.face, q.u, q.v, depth, grad)


@wp.kernel
def depth_sign_winding(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
    bounds: wp.array(dtype=float),  # per mesh: search radius of the query
    accuracy: float,
    threshold: float,
    depth: wp.array2d(dtype=float),
    grad: wp.array2d(dtype=wp.vec3),
):
    b, s = wp.tid()
    m = mesh_index[b]
    mesh = meshes[m]
    p = points[b, s]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, bounds[m], accuracy, threshold)
    _write_depth(b, s, mesh, p, q.result, q.sign, q.face, q.u, q.v, depth, grad)


@wp.kernel
def depth_sign_feature(
    meshes: wp.array(dtype=wp.uint64),
    mesh_index: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
    bounds: wp.array(dtype=float),  # per mesh: search radius of the query
    box_lo: wp.array(dtype=wp.vec3),  # per mesh: bounding box
    box_hi: wp.array(dtype=wp.vec3),
    vertex_base: wp.array(dtype=wp.int32),
    face_base: wp.array(dtype=wp.int32),
    vertex_normals: wp.array(dtype=wp.vec3),
    edge_normals: wp.array(dtype=wp.vec3),
    node_res: int,  # nodes per axis of the node grid; 0: no grid
    node_offset: wp.vec3,  # nodes at lo + (i + offset) * step on each axis
    node_closed: wp.array(dtype=wp.int32),  # per mesh: 1 where the grid may be used
    node_step: wp.array(dtype=wp.vec3),  # per mesh
    node_base: wp.array(dtype=wp.int32),  # per mesh: first node in node_dist / node_sign
    node_dist: wp.array(dtype=float),  # unsigned distance at each node
    node_sign: wp.array(dtype=wp.int32),  # its sign: +1 outside, -1 inside, 0 not sure
    approximate_beyond: float,  # > 0: samples proved deeper than this take the grid's trilinear depth
    depth: wp.array2d(dtype=float),
    grad: wp.array2d(dtype=wp.vec3),
):
    b, s = wp.tid()
    m = mesh_index[b]
    mesh = meshes[m]
    p = points[b, s]
    bound = bounds[m]
    lo = box_lo[m]
    hi = box_hi[m]
    if node_res > 0 and node_closed[m] != 0:
        # On a closed, outward mesh the signed distance is 1-Lipschitz: with u and sg the nearest node's distance and
        # sign and r = |p - node|, sdf(p) >= u - r at an outside node, sdf(p) <= r - u at an
        # inside one, and |sdf(p)| <= u + r anywhere. So a point outside the box, or farther
        # from an outside node than the node is from the surface, is outside with one read;
        # every other point needs only a search of radius u + r (a cell across, not the whole
        # interior bound), and no sign test when the node proves it inside.
        if not _in_box(p, lo, hi, 0.0):
            _write_depth(b, s, mesh, p, False, 1.0, 0, 0.0, 0.0, depth, grad)
            return
        ijk = _nearest_node(p, lo, node_step[m], node_offset, node_res)
        k = node_base[m] + (ijk[0] * node_res + ijk[1]) * node_res + ijk[2]
        u = node_dist[k]
        sg = node_sign[k]
        r = _node_distance(p, ijk, lo, node_step[m], node_offset)
        if sg > 0 and u - r > NODE_SLACK:
            _write_depth(b, s, mesh, p, False, 1.0, 0, 0.0, 0.0, depth, grad)
            return
        if approximate_beyond > 0.0 and sg < 0 and u - r > approximate_beyond and u + r < bound:
            # Proved deeper than approximate_beyond: the exact search of a deep point visits
            # most faces within its depth (all of them at a sphere's centre), so take the
            # grid's trilinear signed distance and its gradient instead (docs/kernels.md).
            # Only where the exact search would surely find a face (u + r < bound): beyond the
            # bound a sample counts as not penetrating, with or without the approximation.
            value, gradient, ok = _node_trilinear(p, lo, node_step[m], node_offset, node_res,
                                                  node_base[m], node_dist, node_sign)
            if ok:
                if value < 0.0:
                    depth[b, s] = -value
                    grad[b, s] = -gradient
                else:
                    depth[b, s] = 0.0
                    grad[b, s] = wp.vec3(0.0, 0.0, 0.0)
                return
        qn = wp.mesh_query_point_no_sign(mesh, p, wp.min(u + r + NODE_SLACK, bound))
        sign_n = float(1.0)
        if qn.result:
            if sg < 0 and r < u - NODE_SLACK:
                sign_n = -1.0
            else:
                c = wp.mesh_eval_position(mesh, qn.face, qn.u, qn.v)
                sign_n = _feature_sign(mesh, qn.face, qn.u, qn.v, p - c, vertex_base[m],
                                       face_base[m], vertex_normals, edge_normals)
        _write_depth(b, s, mesh, p, qn.result, sign_n, qn.face, qn.u, qn.v, depth, grad)
        return
    # Without the grid: most hand samples are centimetres outside. A closest-point search of
    # radius `near` is cheap; beyond it a point is either outside (depth 0) or deep inside.
    # Deep inside needs the box shrunk by `near`; within it one ray tells: on a closed mesh
    # the first face hit is left (normal along the ray) only from inside. Only confirmed
    # interior points pay for the full search up to the interior bound.
    near = wp.min(bound, NEAR_SEARCH)
    q = wp.mesh_query_point_no_sign(mesh, p, near)
    sign = float(1.0)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        sign = _feature_sign(mesh, q.face, q.u, q.v, p - c, vertex_base[m], face_base[m],
                             vertex_normals, edge_normals)
    elif near < bound and _in_box(p, lo, hi, near):
        ray = wp.mesh_query_ray(mesh, p, RAY_DIRECTION, 1.0e6)
        if ray.result:
            if wp.dot(wp.mesh_eval_face_normal(mesh, ray.face), RAY_DIRECTION) > 0.0:
                q = wp.mesh_query_point_no_sign(mesh, p, bound)
                sign = float(-1.0)
    _write_depth(b, s, mesh, p, q.result, sign, q.face, q.u, q.v, depth, grad)
