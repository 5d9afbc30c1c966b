#!/usr/bin/env python3
"""Regenerate every mesh in ``scenes/meshes/``, deterministically.

    .venv/bin/python scripts/make_scene_meshes.py [--data DIR] [--out DIR] [--check]

Meshes written (binary little-endian PLY, float32 positions and vertex normals, int32 triangle indices (16-bit for the gallery's meshes);
Mitsuba's ``ply`` shape reads them):

``stanford-bunny.ply``
    The Stanford Bunny converted from ``<data>/meshes/stanford-bunny.obj`` (default data folder:
    ``../shared/data`` next to the repository, i.e. ``/work/shared/data``). Every one of its 69,451 triangles
    and 34,834 referenced vertices is kept as scanned: no decimation, no hole filling, no vertex welding, no
    reordering (it is **not** watertight: the base has open holes; fine for an opaque object, never a
    translucent one). The OBJ has no normals; smooth vertex normals are added (trimesh's angle-weighted
    vertex normals of the original faces). Coordinates are left as in the OBJ (about 0.16 units tall); the
    scene file scales and places it.

``blob.ply``
    A smooth, closed "creature" for the translucent scene (the seed report uses a dragon): an iso-surface
    of a sum of ellipsoidal Wyvill metaballs (body, neck, head, snout, brow, back ridge, a tail curling
    round its side, three legs folded under it), cut flat where it lies on the floor, extracted with
    ``skimage.measure.marching_cubes`` (Lewiner) on a fixed grid, welded, and checked to be watertight,
    2-manifold, consistently wound, outward-facing, one body, free of degenerate triangles. Vertex normals
    are the normalised field gradient (exact smooth normals of the implicit surface), (0, -1, 0) on the
    flat base. Written in scene units, sized for the room: base exactly on y = 0, centred on x = z = 0,
    0.87 long (x) x 0.43 tall x 0.54 deep, 29,696 triangles; its thinnest parts (snout, tail tip)
    are about 0.125 across (distance along the inward normal), the median is 0.22.

Gallery meshes (``scenes/gallery.xml``), one each from ``<data>/meshes/``: ``gallery-ogre.ply``,
``gallery-beast.ply``, ``gallery-spot.ply``, ``gallery-rocker-arm.ply``, ``gallery-fandisk.ply``,
``gallery-teapot.ply`` (the gallery's bunnies reuse ``stanford-bunny.ply``)
    Every triangle of the source kept (no decimation; the gallery needs >= 300,000 triangles in all);
    vertices merged by position (UV and normal seams of the OBJs split them; the gallery does not texture
    the meshes, so their UVs are dropped); placed in a normalised model space that makes the scene file
    easy to edit: base on y = 0, bounding box centred on x = z = 0, height 1 (so a ``<scale value="h"/>``
    makes an object h tall, and ``<translate y="top"/>`` stands it on a surface at height ``top``), y up.
    Smooth angle-weighted vertex normals (trimesh) on the organic meshes; ``gallery-fandisk.ply`` has none:
    it is a CAD part with sharp creases, and the scene gives it ``face_normals``. The rocker arm and the
    fandisk are checked to be watertight (the rocker arm is the gallery's translucent object).

``../textures/gallery-parquet.png``
    The gallery floor's kd texture: 512 x 512 sRGB, wooden planks in a staggered (running-bond) pattern
    with per-plank tone and smooth grain from a seeded generator; written by our own minimal PNG encoder
    (stdlib zlib, fixed settings), so its bytes are reproducible too.

Everything here is deterministic (fixed grids, numpy float64 maths, the one random texture from a fixed
seed), so rerunning the
script rewrites byte-identical files. ``--check`` only verifies the meshes already in ``--out`` against
freshly generated ones and prints their statistics.
"""
from __future__ import annotations

import argparse
import hashlib
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import trimesh
from skimage import measure

REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA = REPO.parent / "shared" / "data"
DEFAULT_OUT = REPO / "scenes" / "meshes"
TEXTURES = "../textures"          # relative to --out: scenes/textures

BUNNY_TRIANGLES = 69451
MAX_BYTES = 3_000_000


# --------------------------------------------------------------------------------------------------------
# PLY writer (our own: a fixed, minimal header, so output bytes do not depend on a library version)
# --------------------------------------------------------------------------------------------------------
def ply_bytes(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None, comment: str, *,
              compact: bool = False) -> bytes:
    """The PLY file's bytes. ``compact``: 16-bit vertex indices where the mesh has fewer than 65,536
    vertices (the same triangles in 7 bytes instead of 13: the gallery's meshes stay under ``MAX_BYTES``)."""
    v = np.ascontiguousarray(vertices, dtype="<f4")
    itype, iname = ("<u2", "ushort") if compact and len(v) < 65536 else ("<i4", "int")
    f = np.ascontiguousarray(faces, dtype=itype)
    header = ["ply", "format binary_little_endian 1.0", f"comment {comment}",
              f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    cols = [v]
    if normals is not None:
        header += ["property float nx", "property float ny", "property float nz"]
        cols.append(np.ascontiguousarray(normals, dtype="<f4"))
    header += [f"element face {len(f)}", f"property list uchar {iname} vertex_indices", "end_header"]
    vert_rec = np.concatenate(cols, axis=1).astype("<f4")
    face_rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", itype, (3,))])
    face_rec["n"] = 3
    face_rec["i"] = f
    return ("\n".join(header) + "\n").encode("ascii") + vert_rec.tobytes() + face_rec.tobytes()


def describe(name: str, mesh: trimesh.Trimesh) -> str:
    welded = mesh.copy()
    welded.merge_vertices()
    ext = mesh.bounds[1] - mesh.bounds[0]
    return (f"{name}: {len(mesh.faces)} triangles, {len(mesh.vertices)} vertices, "
            f"extent {ext[0]:.3f} x {ext[1]:.3f} x {ext[2]:.3f}, "
            f"watertight={welded.is_watertight}, winding_consistent={welded.is_winding_consistent}, "
            f"bodies={welded.body_count}, euler={welded.euler_number}")


# --------------------------------------------------------------------------------------------------------
# Stanford bunny
# --------------------------------------------------------------------------------------------------------
def make_bunny(data: Path) -> tuple[bytes, trimesh.Trimesh]:
    src = data / "meshes" / "stanford-bunny.obj"
    if not src.exists():
        sys.exit(f"error: {src} not found; pass --data pointing at the shared data folder")
    # process=False: keep faces and vertices exactly as in the file (trimesh only drops the 1,113
    # vertices that no face references).
    mesh = trimesh.load(src, process=False, force="mesh")
    if len(mesh.faces) != BUNNY_TRIANGLES:
        sys.exit(f"error: {src} has {len(mesh.faces)} triangles, expected {BUNNY_TRIANGLES}")
    normals = np.array(mesh.vertex_normals, dtype=np.float64)
    n = np.linalg.norm(normals, axis=1, keepdims=True)
    if not np.all(np.isfinite(normals)) or np.any(n < 0.5):
        sys.exit("error: bunny vertex normals are degenerate")
    normals /= n
    data_bytes = ply_bytes(mesh.vertices, mesh.faces, normals,
                           "Stanford Bunny (Stanford Computer Graphics Laboratory), all 69451 triangles; "
                           "smooth normals added by scripts/make_scene_meshes.py")
    return data_bytes, mesh


# --------------------------------------------------------------------------------------------------------
# Blob creature (implicit surface)
# --------------------------------------------------------------------------------------------------------
# Ellipsoidal metaballs: centre (x, y, z), semi-axes (a, b, c), rotation about z (degrees), weight; times SIZE
# they are in scene units. The creature faces +x and lies on the floor y = 0 (belly and legs cut flat there).
BALLS = [
    # centre                  semi-axes            rot_z  weight
    ((0.00, 0.13, 0.00), (0.26, 0.19, 0.20), 0.0, 1.0),    # body
    ((0.19, 0.22, 0.00), (0.13, 0.11, 0.11), 35.0, 0.9),   # neck
    ((0.28, 0.31, 0.00), (0.12, 0.10, 0.10), 0.0, 1.0),    # head
    ((0.37, 0.29, 0.00), (0.09, 0.075, 0.08), -10.0, 0.8),  # snout
    ((0.25, 0.38, 0.00), (0.09, 0.07, 0.10), -20.0, 0.8),   # brow
    ((0.00, 0.29, 0.00), (0.19, 0.065, 0.075), 0.0, 0.7),  # back ridge
    ((-0.24, 0.10, 0.03), (0.15, 0.11, 0.12), -10.0, 0.9),  # tail base
    ((-0.34, 0.09, 0.13), (0.13, 0.11, 0.11), 0.0, 0.85),  # tail middle, curling round the side
    ((-0.33, 0.09, 0.25), (0.11, 0.11, 0.11), 0.0, 0.85),  # tail tip
    ((0.13, 0.06, 0.12), (0.10, 0.10, 0.10), 0.0, 0.9),    # front legs, folded under the body
    ((0.13, 0.06, -0.12), (0.10, 0.10, 0.10), 0.0, 0.9),
    ((-0.12, 0.06, -0.13), (0.10, 0.10, 0.10), 0.0, 0.9),  # hind leg (the other one is under the tail)
]
SIZE = 1.00         # uniform scale applied to the centres and semi-axes above
ISO = 0.3           # iso-level of the summed Wyvill field
INFLATE = 1.35      # each ball's field reaches INFLATE times its semi-axes
GRID = 0.0090       # marching-cubes cell size, scene units
FLOOR_CUT = 0.0     # the creature lies flat on y = FLOOR_CUT
SNAP = 0.005        # grid field values are kept at least this far from ISO


def blob_field(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Field value and gradient at points ``p`` (N, 3); inside where value > ISO."""
    val = np.zeros(len(p))
    grad = np.zeros_like(p)
    for (c, axes, rot, w) in BALLS:
        t = np.radians(rot)
        # rows of R: the ball's local axes in model space (rotation about z)
        R = np.array([[np.cos(t), np.sin(t), 0.0], [-np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
        S = 1.0 / (INFLATE * SIZE * np.asarray(axes))
        M = S[:, None] * R                      # local, normalised coordinates q = M (p - c)
        q = (p - SIZE * np.asarray(c)) @ M.T
        r2 = np.sum(q * q, axis=1)
        inside = r2 < 1.0
        g = np.where(inside, (1.0 - r2), 0.0)
        val += w * g ** 3
        # d/dp (1 - r2)^3 = -6 (1 - r2)^2 q^T M
        grad += (w * (-6.0) * g ** 2)[:, None] * (q @ M)
    return val, grad


def make_blob() -> tuple[bytes, trimesh.Trimesh]:
    # grid: x-z from lo to hi; y layers at FLOOR_CUT + (k + 1/2) GRID, k >= -3, so that the floor plane lies
    # half-way between two layers
    lo = np.array([-0.60, FLOOR_CUT - 2.5 * GRID, -0.40])
    hi = np.array([0.55, 0.55, 0.50])
    n = np.ceil((hi - lo) / GRID).astype(int) + 1
    axes = [lo[i] + GRID * np.arange(n[i]) for i in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    val, _ = blob_field(pts)
    vol = val.reshape(n)
    # Flat base: cut the creature with the plane y = FLOOR_CUT. The layer just below the plane mirrors the
    # field of the layer above about ISO, so each vertical grid edge that crosses the surface there crosses
    # it exactly on the plane (linear interpolation), and the layers further down are outside.
    j0 = 2                                           # the layer at FLOOR_CUT - GRID / 2
    above = vol[:, j0 + 1, :]
    vol[:, j0, :] = np.where(above > ISO, 2.0 * ISO - above, ISO - 1.0)
    vol[:, :j0, :] = ISO - 1.0
    # keep grid values a little away from ISO (same side): marching cubes then puts no vertex within a few
    # percent of a cell of a grid point, so there are no sliver triangles; the surface moves < 0.1 GRID
    vol = np.where(vol >= ISO, np.maximum(vol, ISO + SNAP), np.minimum(vol, ISO - SNAP))
    # the surface must not touch the grid boundary (that would open it)
    border = np.concatenate([vol[[0, -1]].ravel(), vol[:, [0, -1]].ravel(), vol[:, :, [0, -1]].ravel()])
    if border.max() >= ISO:
        sys.exit("error: blob touches the grid boundary")
    verts, faces, _, _ = measure.marching_cubes(vol, level=ISO, spacing=(GRID,) * 3,
                                                allow_degenerate=False, method="lewiner")
    verts = verts + lo
    base = np.abs(verts[:, 1] - FLOOR_CUT) < 1e-6 * GRID
    verts[base, 1] = FLOOR_CUT                        # exactly (not to rounding)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if mesh.volume < 0:               # make the winding outward (Mitsuba does not care, trimesh does)
        mesh.invert()
    # centre in x and z (the base is on y = 0 already); no scaling
    b = mesh.bounds
    shift = np.array([-(b[0, 0] + b[1, 0]) / 2, 0.0, -(b[0, 2] + b[1, 2]) / 2])
    model_verts = np.asarray(mesh.vertices).copy()
    mesh = trimesh.Trimesh(model_verts + shift, mesh.faces, process=False)
    # exact smooth normals: minus the field gradient (the field decreases outwards); the flat base (rim
    # included) gets the floor-facing normal (0, -1, 0)
    _, grad = blob_field(model_verts)
    normals = -grad
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    on_base = model_verts[:, 1] == FLOOR_CUT
    if np.min(norm[~on_base]) < 1e-6:
        sys.exit("error: blob field gradient vanishes on the surface")
    normals = normals / np.maximum(norm, 1e-30)
    normals[on_base] = (0.0, -1.0, 0.0)
    check = mesh.copy()
    if not (check.is_watertight and check.is_winding_consistent and check.body_count == 1
            and check.volume > 0):
        sys.exit("error: blob is not a single closed, consistently wound, outward-facing surface")
    if np.min(mesh.area_faces) < 1e-10:
        sys.exit("error: blob has a degenerate triangle")
    if np.min(np.sum(normals * mesh.vertex_normals, axis=1)) < 0.0:
        sys.exit("error: blob vertex normals disagree with the face orientation")
    data_bytes = ply_bytes(mesh.vertices, mesh.faces, normals,
                           "matedit blob creature: metaball iso-surface, scripts/make_scene_meshes.py")
    return data_bytes, mesh


# --------------------------------------------------------------------------------------------------------
# Gallery meshes (scenes/gallery.xml)
# --------------------------------------------------------------------------------------------------------
#: source file, triangles expected, watertight expected, smooth normals, description for the PLY comment
GALLERY = {
    "gallery-ogre.ply": ("ogre.obj", 124008, False, True, "ogre character (Kiaran Ritchie)"),
    "gallery-beast.ply": ("beast.obj", 64618, False, True, "beast creature (Autodesk)"),
    "gallery-spot.ply": ("spot.obj", 5856, True, True, "Spot the cow (Keenan Crane, CC0)"),
    "gallery-rocker-arm.ply": ("rocker-arm.obj", 20088, True, True, "rocker arm (INRIA, AIM@SHAPE)"),
    "gallery-fandisk.ply": ("fandisk.obj", 12946, True, False, "fandisk (Hugues Hoppe)"),
    "gallery-teapot.ply": ("teapot.obj", 6320, False, True, "Utah teapot (Martin Newell)"),
}


def make_gallery_mesh(data: Path, name: str) -> tuple[bytes, trimesh.Trimesh]:
    """One gallery mesh: all source triangles, merged by position, normalised (base y = 0, centred, height 1)."""
    src_name, n_tri, closed, smooth, what = GALLERY[name]
    src = data / "meshes" / src_name
    if not src.exists():
        sys.exit(f"error: {src} not found; pass --data pointing at the shared data folder")
    raw = trimesh.load(src, process=False, force="mesh")
    if len(raw.faces) != n_tri:
        sys.exit(f"error: {src} has {len(raw.faces)} triangles, expected {n_tri}")
    # merge by position only (not by UV or normal), keep every face and its order
    mesh = trimesh.Trimesh(np.asarray(raw.vertices, dtype=np.float64), np.asarray(raw.faces), process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) != n_tri:
        sys.exit(f"error: {name} lost triangles while merging vertices")
    b = mesh.bounds
    shift = -np.array([(b[0, 0] + b[1, 0]) / 2, b[0, 1], (b[0, 2] + b[1, 2]) / 2])
    verts = (np.asarray(mesh.vertices) + shift) / (b[1, 1] - b[0, 1])
    mesh = trimesh.Trimesh(verts, mesh.faces, process=False)
    if closed:
        check = mesh.copy()
        if not (check.is_watertight and check.is_winding_consistent and check.body_count == 1):
            sys.exit(f"error: {name} should be one closed, consistently wound surface")
    normals = None
    if smooth:
        normals = np.array(mesh.vertex_normals, dtype=np.float64)
        # a vertex between two folded-over faces (the beast has two) has opposite face normals that cancel:
        # give it the normal of one adjacent face (the last one listed for it)
        cancel = np.linalg.norm(normals, axis=1) < 0.5
        face_of = np.zeros(len(verts), dtype=np.int64)
        face_of[mesh.faces.ravel()] = np.repeat(np.arange(len(mesh.faces)), 3)
        normals[cancel] = mesh.face_normals[face_of[cancel]]
        n = np.linalg.norm(normals, axis=1, keepdims=True)
        if not np.all(np.isfinite(normals)) or np.any(n < 0.5):
            sys.exit(f"error: {name} vertex normals are degenerate")
        normals /= n
    comment = f"{what}, all {n_tri} triangles, merged by position and normalised by scripts/make_scene_meshes.py"
    return ply_bytes(mesh.vertices, mesh.faces, normals, comment, compact=True), mesh


# --------------------------------------------------------------------------------------------------------
# Gallery floor texture
# --------------------------------------------------------------------------------------------------------
PARQUET_SIZE = 512        # texels per side; the texture spans the whole floor (no tiling)
PARQUET_ROWS = 24         # plank rows across the texture (along v)
PARQUET_PER_ROW = 4       # planks per row (along u); rows are offset by a third of a plank (running bond)
PARQUET_SEED = 14


def png_bytes(rgb: np.ndarray) -> bytes:
    """An 8-bit RGB PNG (sRGB chunk set), encoded with stdlib zlib at fixed settings: reproducible bytes."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(tag: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"sRGB", b"\x00") + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def make_parquet() -> bytes:
    """Wooden planks: per-plank tone (seeded), smooth grain along the plank, dark joints; sRGB 8-bit."""
    n = PARQUET_SIZE
    rng = np.random.default_rng(PARQUET_SEED)
    rows = PARQUET_ROWS
    plank_h = n / rows
    plank_w = n / PARQUET_PER_ROW
    v, u = np.mgrid[0:n, 0:n].astype(np.float64) + 0.5
    row = np.floor(v / plank_h).astype(int)
    u_shift = u + (row % 3) * plank_w / 3.0
    col = np.floor(u_shift / plank_w).astype(int) % PARQUET_PER_ROW
    plank = row * PARQUET_PER_ROW + col
    tone = rng.uniform(0.78, 1.12, rows * PARQUET_PER_ROW)
    phase = rng.uniform(0, 2 * np.pi, (rows * PARQUET_PER_ROW, 3))
    base = np.array([0.62, 0.42, 0.24])            # sRGB of a mid oak
    vv = (v % plank_h) / plank_h
    grain = (0.06 * np.sin(2 * np.pi * (3.0 * vv + 0.15 * np.sin(u_shift / 37.0)) + phase[plank, 0])
             + 0.04 * np.sin(2 * np.pi * (7.0 * vv + 0.3 * np.sin(u_shift / 23.0)) + phase[plank, 1]))
    shade = tone[plank] * (1.0 + grain)
    joint = ((v % plank_h) < 1.5) | ((u_shift % plank_w) < 1.5)
    shade = np.where(joint, 0.45, shade)
    rgb = np.clip(base[None, None, :] * shade[..., None], 0, 1)
    return png_bytes(np.round(rgb * 255.0).astype(np.uint8))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA,
                    help=f"shared data folder holding meshes/stanford-bunny.obj (default {DEFAULT_DATA})")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    ap.add_argument("--check", action="store_true",
                    help="do not write: verify the files in --out equal freshly generated ones")
    args = ap.parse_args(argv)

    ok = True
    jobs = [("stanford-bunny.ply", lambda: make_bunny(args.data)), ("blob.ply", make_blob)]
    jobs += [(name, lambda name=name: make_gallery_mesh(args.data, name)) for name in GALLERY]
    jobs += [(f"{TEXTURES}/gallery-parquet.png", lambda: (make_parquet(), None))]
    for name, make in jobs:
        data, mesh = make()
        if len(data) > MAX_BYTES:
            sys.exit(f"error: {name} is {len(data)} bytes, over the {MAX_BYTES} byte limit")
        digest = hashlib.sha256(data).hexdigest()[:16]
        path = (args.out / name).resolve()
        if args.check:
            same = path.exists() and path.read_bytes() == data
            ok &= same
            print(f"{'ok  ' if same else 'DIFF'} {path}")
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_bytes(data)
            tmp.replace(path)
            print(f"wrote {path} ({len(data)} bytes, sha256 {digest})")
        if mesh is not None:
            print("   ", describe(name, mesh))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
