"""Reduced copies of the Go2's visual meshes, for the views that draw them.

Menagerie's Go2 draws 197k triangles per robot (``base_4`` alone 60k). At the third-person
view's 640x360 pixels a robot spans about 200 pixels, a few triangles per pixel, and a software
rasteriser (Mesa llvmpipe, the EGL device of a machine without a GPU) spends most of a frame on
them. :func:`reduce_meshes` swaps each mesh of an ``mjcf`` model for a copy simplified by quadric
edge collapse (Garland–Heckbert, ``fast_simplification``) to ``keep_fraction`` of its triangles:
each collapse removes the edge whose merged vertex ``v`` has the least quadric error
``Σ_planes (nᵀ v + d)²`` over the planes of the faces around it, so flat and gently curved parts
go first and silhouettes stay.

Only visual geoms use these meshes (``go2.xml`` class ``visual``: ``contype = conaffinity = 0``)
and every Go2 body has an explicit ``<inertial>``, so the dynamics are unchanged (tests compare
the compiled model's inertial and collision arrays and a rollout, bit for bit). The wrist cameras
never draw the meshes (geom group 2); they draw the collision primitives.

Reduced meshes are cached in memory and on disk (``$XDG_CACHE_HOME/hclm_lerobot/render_meshes``,
by a hash of the source bytes and the fraction), written atomically so parallel workers can share
the cache.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np
from dm_control import mjcf

from hclm_lerobot.errors import AssetError, ConfigError

CACHE_VERSION = 1  # bump when the reduction or the file format changes


def cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "hclm_lerobot" / "render_meshes"


def parse_obj(contents: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(n, 3)`` float64 and triangles ``(m, 3)`` int (0-based) of a Wavefront OBJ.

    Polygons are fanned into triangles; texture and normal indices are dropped.
    """
    verts: list[str] = []
    tris: list[tuple[int, int, int]] = []
    for raw in contents.decode("utf-8", errors="replace").splitlines():
        if raw.startswith("v "):
            verts.append(raw[2:])
        elif raw.startswith("f "):
            idx = [int(tok.split("/", 1)[0]) for tok in raw[2:].split()]
            tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    if not verts or not tris:
        raise AssetError("OBJ mesh without vertices or faces")
    v = np.array(" ".join(verts).split(), dtype=np.float64).reshape(-1, 3)
    f = np.array(tris, dtype=np.int64)
    f = np.where(f < 0, f + len(v), f - 1)  # OBJ indices are 1-based, negative ones count from the end
    if f.min() < 0 or f.max() >= len(v):
        raise AssetError(f"OBJ face index out of range (mesh has {len(v)} vertices)")
    return v, f


def weld(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices (OBJ exports repeat a vertex per face corner)."""
    uniq, inverse = np.unique(verts, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)[faces]


def reduce_mesh(verts: np.ndarray, faces: np.ndarray, keep_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse simplification to about ``keep_fraction`` of the triangles."""
    import fast_simplification

    v, f = weld(verts, faces)
    if keep_fraction >= 1.0:
        return v, f
    out_v, out_f = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32), target_reduction=1.0 - keep_fraction)
    return np.asarray(out_v, dtype=np.float64), np.asarray(out_f, dtype=np.int64)


def obj_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode()


@functools.lru_cache(maxsize=64)
def reduced_obj(contents: bytes, keep_fraction: float) -> bytes:
    """The reduced OBJ of an OBJ file's bytes (disk cache first)."""
    key = hashlib.sha256(contents + f"|{keep_fraction:.6f}|{CACHE_VERSION}".encode()).hexdigest()[:32]
    path = cache_dir() / f"{key}.obj"
    try:
        return path.read_bytes()
    except OSError:
        pass
    data = obj_bytes(*reduce_mesh(*parse_obj(contents), keep_fraction))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as tmp:
            tmp.write(data)
        os.replace(tmp.name, path)
    except OSError:  # a read-only home still renders, it just reduces again next time
        pass
    return data


def reduce_meshes(root: mjcf.RootElement, keep_fraction: float) -> int:
    """Replace every OBJ mesh asset of ``root`` by its reduced copy; the number replaced."""
    if not 0.0 < keep_fraction <= 1.0:
        raise ConfigError(f"{keep_fraction=} must be in (0, 1]")
    if keep_fraction == 1.0:
        return 0
    n = 0
    for mesh in root.find_all("mesh"):
        asset = mesh.file
        if asset is None or asset.extension.lower() != ".obj":
            continue
        mesh.file = mjcf.Asset(reduced_obj(asset.contents, float(keep_fraction)), ".obj", prefix=asset.prefix)
        n += 1
    return n
