"""The small ground-truth images committed in ``tests/references/``, and how they are made.

Each entry is ``<name>.exr`` (the image; G-buffer fields as extra channels) and ``<name>.json`` (the scene
file and its content hash, stage, resolution, spp, seed, the reference's own noise, versions). Tests
compare the fast path against them, so CI needs no long reference render; ``test_compare.py`` fails when a
committed reference no longer matches its scene's hash. Regenerate all of them with one command::

    .venv/bin/python scripts/make_test_references.py
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "tests" / "references"
REGENERATE = ".venv/bin/python scripts/make_test_references.py"


@dataclass(frozen=True)
class CommittedReference:
    """One committed reference: what to render (scene relative to the repository root)."""

    name: str
    scene: str
    stage: str
    res: tuple[int, int]
    spp: int
    seed: int = 0

    @property
    def scene_path(self) -> Path:
        return ROOT / self.scene

    @property
    def exr(self) -> Path:
        return FOLDER / f"{self.name}.exr"

    @property
    def json(self) -> Path:
        return FOLDER / f"{self.name}.json"


#: Every committed reference. 64x64 keeps each file small (< 100 kB) and every test fast. (The gallery, the
#: complex scene, with 385k triangles and three lights, takes the longest to make: a few minutes.)
REFERENCES = (
    CommittedReference("cornell_direct_64", "scenes/cornell.xml", "direct", (64, 64), 4096),
    CommittedReference("cornell_lights_direct_64", "tests/references/scenes/cornell_lights.xml", "direct",
                       (64, 64), 4096),
    CommittedReference("bunny_direct_64", "scenes/bunny.xml", "direct", (64, 64), 4096),
    CommittedReference("cornell_gbuffer_64", "scenes/cornell.xml", "gbuffer", (64, 64), 4096),
    CommittedReference("gallery_direct_64", "scenes/gallery.xml", "direct", (64, 64), 4096),
)
BY_NAME = {r.name: r for r in REFERENCES}


def load(name: str) -> tuple[dict, dict]:
    """(images, metadata) of a committed reference: ``images["RGB"]`` and any extra channels."""
    from matedit.core.imageio import read_exr_channels, read_json

    ref = BY_NAME[name]
    return read_exr_channels(ref.exr), read_json(ref.json)


def make(ref: CommittedReference) -> dict:
    """Render one reference and write its EXR and JSON; returns the metadata."""
    import mitsuba as mi

    import reference
    from matedit.app.compare import gbuffer_reference
    from matedit.core.imageio import write_exr, write_json
    from matedit.core.provenance import provenance
    from reference.integrators import INTEGRATOR_VERSION
    from reference.render import ReferenceSettings, noise_relmse, render_reference
    from reference.scene import scene_hash

    variant = reference.use_variant()
    scene = reference.load_scene(ref.scene_path, res=ref.res)
    meta = {"name": ref.name, "scene": ref.scene, "scene_hash": scene_hash(ref.scene_path), "stage": ref.stage,
            "resolution": list(ref.res), "spp": ref.spp, "seed": ref.seed, "regenerate": REGENERATE,
            "integrator_version": INTEGRATOR_VERSION, "mitsuba_version": mi.__version__}
    if ref.stage == "direct":
        result = render_reference(scene, "direct", ReferenceSettings(spp=ref.spp, seed=ref.seed, max_depth=2),
                                  progress=False)
        write_exr(ref.exr, result.image)
        meta.update(noise_relmse=result.noise_relmse, method=result.method)
    elif ref.stage == "gbuffer":
        aov = gbuffer_reference(scene, spp=ref.spp, seed=ref.seed)
        h0, h1 = aov["halves"]
        # shape_index is left out: it holds Dr.Jit registry ids, which depend on what the process loaded
        # before; tests render it live.
        write_exr(ref.exr, aov["kd"], channels={"position": aov["position"], "normal": aov["normal"]})
        meta.update(method="Mitsuba aov integrator (box filter)",
                    noise_relmse=noise_relmse(h0["kd"], h1["kd"], aov["kd"]),
                    # Mean |half - half| / 2: the error of the full render, per component.
                    position_noise=float(np.abs(h0["position"] - h1["position"]).mean() / 2),
                    normal_noise=float(np.abs(h0["normal"] - h1["normal"]).mean() / 2))
    else:
        raise ValueError(f"no committed reference for stage {ref.stage}")
    meta.update(provenance(variant))
    write_json(ref.json, meta)
    return meta
