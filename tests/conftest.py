"""Shared fixtures: the variant, small scenes written on the fly, the repository root."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"

# Keep Dr.Jit to the CI machine's two cores and make renders reproducible across runs.
os.environ.setdefault("MATEDIT_VARIANT", "llvm_ad_rgb")


@pytest.fixture(scope="session", autouse=True)
def variant():
    import reference
    return reference.use_variant()


def phong_xml(kd="0.5, 0.5, 0.5", ks="0.2, 0.2, 0.2", alpha="20", bsdf_id=None) -> str:
    ident = f' id="{bsdf_id}"' if bsdf_id else ""
    return (f'<bsdf type="phong"{ident}><rgb name="kd" value="{kd}"/><rgb name="ks" value="{ks}"/>'
            f'<float name="alpha" value="{alpha}"/></bsdf>')


def scene_xml(shapes: str = "", *, width=32, height=32, emitters: str | None = None, extra: str = "") -> str:
    """A small valid scene (camera looking down -z at a floor) with extra shapes/emitters spliced in."""
    if emitters is None:
        emitters = '<emitter type="point"><point name="position" x="0" y="0" z="2"/>' \
                   '<rgb name="intensity" value="5"/></emitter>'
    return f"""<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="{width}"/><integer name="height" value="{height}"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    {emitters}
    <shape type="rectangle" id="floor">{phong_xml(bsdf_id="floor_bsdf")}</shape>
    {shapes}
    {extra}
</scene>
"""


@pytest.fixture
def write_scene(tmp_path):
    """Write a scene text into a fresh folder and return its path."""
    def write(text: str, name: str = "scene.xml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path
    return write
