"""Lazy, quiet Warp start-up and the bridge between torch devices/streams and Warp.

Warp is imported and initialised on first use only, so `import touchgrasp.kernels` stays cheap
and a process that never queries a mesh never compiles a kernel. Kernels live in Warp modules
(`_wp_kernels` for the mesh queries, `_wp_collision` for the sphere pairs, ...), each compiled
once per device and cached on disk by Warp itself.
"""
from __future__ import annotations

import contextlib
import importlib
import os
import sys
import threading
import warnings
from typing import Any

import torch

_lock = threading.Lock()
_state: dict[str, Any] = {}


def warp():
    """The initialised `warp` module (quiet; kernel cache in Warp's default cache dir)."""
    wp = _state.get("wp")
    if wp is not None:
        return wp
    with _lock:
        if "wp" not in _state:
            import warp as wp_mod

            wp_mod.config.quiet = True
            if torch.cuda.is_available():
                wp_mod.init()
            else:
                # Without a CUDA driver Warp still probes for one and reports the miss, natively,
                # on every start: expected on CPU machines, so keep it off the user's terminal.
                with _silenced(), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    wp_mod.init()
            _state["wp"] = wp_mod
    return _state["wp"]


@contextlib.contextmanager
def _silenced():
    """Redirect the process's stdout/stderr file descriptors to /dev/null (native prints too)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = []
    try:
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        yield
        return
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(null, fd)
            except OSError:
                pass
        yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)


def wp_module(name: str):
    """One of this package's modules of Warp kernels (``_wp_kernels``, ``_wp_collision``,
    ``_wp_fk``), imported after `warp()` so that Warp is initialised first and quietly."""
    mod = _state.get(name)
    if mod is None:
        warp()
        mod = importlib.import_module(f"{__package__}.{name}")
        _state[name] = mod
    return mod


def wp_kernels():
    """The distance-field and area kernels (`_wp_kernels`)."""
    return wp_module("_wp_kernels")


def wp_collision():
    """The self-collision kernel (`_wp_collision`)."""
    return wp_module("_wp_collision")


def torch_device(device: "str | torch.device | None") -> torch.device:
    """Normalise a device argument; `cuda` without an index means the current CUDA device."""
    if device is None:
        return torch.device("cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and dev.index is None:
        dev = torch.device("cuda", torch.cuda.current_device())
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"touchgrasp.kernels runs on cpu or cuda, not {dev.type!r}")
    return dev


def wp_device(device: torch.device) -> str:
    return "cpu" if device.type == "cpu" else f"cuda:{device.index}"


_streams: dict[tuple[int, int], Any] = {}


def _warp_stream(torch_stream):
    """The Warp view of a torch CUDA stream, made once per stream (a launch needs it each time)."""
    key = (torch_stream.device.index, torch_stream.cuda_stream)
    stream = _streams.get(key)
    if stream is None:
        stream = warp().stream_from_torch(torch_stream)
        _streams[key] = stream
    return stream


def launch(kernel, dim, inputs, device: torch.device) -> None:
    """Launch on the torch stream current for `device`, so no host synchronisation is needed."""
    wp = warp()
    if device.type == "cuda":
        stream = _warp_stream(torch.cuda.current_stream(device))
        wp.launch(kernel, dim=dim, inputs=inputs, device=wp_device(device), stream=stream,
                  record_tape=False)
    else:
        wp.launch(kernel, dim=dim, inputs=inputs, device="cpu", record_tape=False)


def as_wp(t: torch.Tensor, dtype=None):
    """Zero-copy view of a contiguous torch tensor as a Warp array descriptor.

    The bare descriptor (return_ctype) skips building a wp.array object: launches take it as is,
    and at small batch sizes the wrapping would cost more than the kernel.
    """
    wp = warp()
    return wp.from_torch(t, dtype=dtype, requires_grad=False, return_ctype=True)
