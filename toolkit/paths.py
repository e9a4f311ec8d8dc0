"""Where touchgrasp finds data it does not ship, and where it keeps caches.

- Reference assets: ``$TOUCHGRASP_ASSETS``, else ``../shared/assets`` next to the current
  checkout when it exists.
- YCB root: ``$TOUCHGRASP_YCB_ROOT``, else ``ycb/`` under the reference assets. Recipes name YCB meshes as ``ycb:NAME``.
- Shadow Hand reference assets: ``$TOUCHGRASP_SHADOW_ROOT`` (a folder holding a Shadow Hand URDF).
- Cache: ``$TOUCHGRASP_CACHE``, else ``$XDG_CACHE_HOME/touchgrasp``, else ``~/.cache/touchgrasp``
  (never beside read-only data).
"""
from __future__ import annotations

import os
from pathlib import Path


def _repo_root() -> Path:
    return Path(__file__).resolve().parent.parent


def shared_assets_root() -> Path | None:
    """``../shared/assets`` beside the repository, or ``$TOUCHGRASP_ASSETS``; None if absent."""
    env = os.environ.get("TOUCHGRASP_ASSETS")
    if env:
        return Path(env)
    cand = _repo_root().parent / "shared" / "assets"
    return cand if cand.is_dir() else None


def ycb_root() -> Path | None:
    env = os.environ.get("TOUCHGRASP_YCB_ROOT")
    if env:
        return Path(env)
    root = shared_assets_root()
    if root is not None and (root / "ycb").is_dir():
        return root / "ycb"
    return None


def cache_dir(*sub: str) -> Path:
    base = os.environ.get("TOUCHGRASP_CACHE")
    if base:
        root = Path(base)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = Path(xdg) / "touchgrasp" if xdg else Path.home() / ".cache" / "touchgrasp"
    path = root.joinpath(*sub)
    path.mkdir(parents=True, exist_ok=True)
    return path
