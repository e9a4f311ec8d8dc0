"""Generation speed of the procedural objects and of the bundled dataset build.

Prints, per category, the mean time to generate one object (geometry, part labels, tasks) and
to write it through the USD store, with the ratio to the bottle (the simplest generator: two
revolutions), measured in the same run; then the time of all manifest objects.

    python bench/objects_build.py [--seeds 5] [--device cpu]

Generation runs on the CPU (manifold3d); there is no GPU path, so --device only accepts cpu.
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="objects per category")
    ap.add_argument("--device", choices=["cpu"], default="cpu", help="generation is CPU-only")
    args = ap.parse_args()

    import touchgrasp.annotations as bundled
    from touchgrasp import objects
    from touchgrasp.dataset import save
    from touchgrasp.objects.bundle import object_bytes, read_manifest

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in objects.list_categories():
            objects.generate(c, 0)  # warm caches and imports
            t0 = time.perf_counter()
            anns = [objects.generate(c, s) for s in range(args.seeds)]
            t1 = time.perf_counter()
            for a in anns:
                save(a, Path(tmp) / f"{a.name}.usdc", overwrite=True)
            t2 = time.perf_counter()
            faces = sum(a.num_faces for a in anns) / len(anns)
            rows.append((c, faces, (t1 - t0) / args.seeds, (t2 - t1) / args.seeds))
        base = next(r for r in rows if r[0] == "bottle")[2]
        print(f"machine: {platform.machine()} {platform.processor() or ''} ({args.seeds} seeds per category)")
        print(f"{'category':15s} {'faces':>6s} {'generate ms':>12s} {'x bottle':>9s} {'save ms':>8s}")
        for c, f, g, s in rows:
            print(f"{c:15s} {f:6.0f} {1e3 * g:12.2f} {g / base:9.2f} {1e3 * s:8.2f}")

        manifest = read_manifest(bundled.manifest_path())
        t0 = time.perf_counter()
        for e in manifest.entries:
            objects.generate(e.category, e.seed, name=e.name, **e.overrides)
        t1 = time.perf_counter()
        for e in manifest.entries:
            object_bytes(e, manifest.format, workdir=tmp)
        t2 = time.perf_counter()
    n = len(manifest.entries)
    print(f"\nbundled manifest: {n} objects")
    print(f"  generate only          {t1 - t0:7.2f} s  ({1e3 * (t1 - t0) / n:.1f} ms/object)")
    print(f"  generate + usdc bytes  {t2 - t1:7.2f} s  ({1e3 * (t2 - t1) / n:.1f} ms/object, x{(t2 - t1) / (t1 - t0):.2f} of generate only)")


if __name__ == "__main__":
    main()
