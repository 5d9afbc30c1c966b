"""Shared fixtures: the variant (every available backend for the fast tests), small scenes written on the
fly, the repository root, and images of failing render tests.

Variants (as Mitsuba's own test suite does): every test runs under the session fixture ``variant``. Tests
not marked ``slow`` are parametrised over every variant matedit supports (``llvm_ad_rgb``, and
``cuda_ad_rgb`` where a CUDA device exists; elsewhere those runs are skipped, saying so); ``slow`` tests
(the Mitsuba-verified Monte Carlo checks) run on ``$MATEDIT_VARIANT``, default ``llvm_ad_rgb``. pytest
groups the tests by this session-scoped parameter, so each backend is set up once and module fixtures
are built under the variant of their tests. ``MATEDIT_VARIANT`` is set to the active variant, so code
that calls ``reference.use_variant()`` (and CLI subprocesses) follow it.

``-m "not slow"`` runs the fast tests alone (about two minutes on 2 cores); CI runs everything.
"""
from __future__ import annotations

import os
from pathlib import Path

import drjit as dr
import numpy as np
import pytest

import reference
from matedit.core.imageio import write_exr, write_png

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
#: Where failing render tests leave their images (``save_images``); CI keeps it with the log.
FAILURE_DIR = Path(os.environ.get("MATEDIT_TEST_IMAGES", ROOT / "out" / "test-failures"))

DEFAULT_VARIANT = os.environ.get("MATEDIT_VARIANT", reference.DEFAULT_VARIANT)
_BACKENDS = {"llvm_ad_rgb": dr.JitBackend.LLVM, "cuda_ad_rgb": dr.JitBackend.CUDA}


def _missing_backend(name: str) -> str | None:
    """Why ``name`` cannot run here, or None."""
    backend = _BACKENDS.get(name)
    if backend is None:
        return f"{name} is not a variant matedit supports"
    if not dr.has_backend(backend):
        return f"{name}: no {'CUDA device' if backend == dr.JitBackend.CUDA else 'libLLVM'} on this machine"
    return None


def pytest_generate_tests(metafunc):
    if "variant" not in metafunc.fixturenames:
        return
    slow = metafunc.definition.get_closest_marker("slow") is not None
    params = [DEFAULT_VARIANT] if slow else list(dict.fromkeys([DEFAULT_VARIANT, *reference.SUPPORTED_VARIANTS]))
    metafunc.parametrize("variant", params, indirect=True, scope="session")


@pytest.fixture(scope="session", autouse=True)
def variant(request):
    """The Mitsuba variant of this test (see the module docstring); skips where its backend is missing."""
    name = getattr(request, "param", DEFAULT_VARIANT)
    why = _missing_backend(name)
    if why:
        pytest.skip(why)
    os.environ["MATEDIT_VARIANT"] = name
    return reference.use_variant(name)


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if rep.when == "call":
        item.stash[_FAILED] = rep.failed


_FAILED = pytest.StashKey[bool]()


@pytest.fixture
def save_images(request):
    """``save_images(name=array, ...)``: images a render test compares; written (EXR + PNG) to
    ``out/test-failures/<test>/`` only if the test fails, so a failing comparison can be looked at."""
    images: dict = {}

    def keep(**named):
        images.update({k: np.asarray(v, dtype=np.float32) for k, v in named.items()})

    yield keep
    if request.node.stash.get(_FAILED, False) and images:
        folder = FAILURE_DIR / request.node.name.replace("/", "_").replace("[", "_").replace("]", "")
        folder.mkdir(parents=True, exist_ok=True)
        for name, image in images.items():
            image = np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0)
            if image.ndim == 2:
                image = np.repeat(image[..., None], 3, axis=2)
            write_exr(folder / f"{name}.exr", image[..., :3])
            write_png(folder / f"{name}.png", image[..., :3])
        print(f"images of the failing test written to {folder}")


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
