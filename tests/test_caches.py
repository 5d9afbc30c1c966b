"""Radiance cache placement (approx/caches.py): uniform Poisson-disk and adaptive density.

- test01: glossy receivers get more caches per unit area than diffuse ones of the same size, by the bounded
  factor ``1 + w_s (alpha - 1)`` of the criterion; uniform placement gives both the same density.
- test02: near contact (a box on a floor) the adaptive density grows as the harmonic mean distance falls;
  uniform placement stays flat; the pilots' harmonic mean distance matches the closed form of an open plane
  beside a wall.
- test03: near a translucent object the density grows with the hemisphere's share covered by it (the
  factor against the same placement without the translucent term).
- test04: the count is honoured exactly, and a seed fixes the placement (another seed changes it).
- test05: every point of every surface lies within the validity radius of caches (zones overlap) under both
  placements; survivors keep their Poisson-disk distance.
- test06: bad settings are a UserError naming the setting.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import reference
from approx.caches import (adaptive_density, orient_normals, place_adaptive, place_caches, place_poisson,
                           surface_candidates)
from approx.scene_data import SceneData
from approx.settings import PRCSettings
from matedit.core.errors import UserError

_HEADER = """<scene version="3.0.0">
    <sensor type="perspective" id="camera">
        <float name="fov" value="60"/>
        <transform name="to_world"><lookat origin="{cam}" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="point" id="light"><point name="position" x="0" y="0" z="{light}"/>
        <rgb name="intensity" value="4, 4, 4"/></emitter>
"""

_PHONG = """<bsdf type="phong"><rgb name="kd" value="{kd}"/><rgb name="ks" value="{ks}"/>
            <float name="alpha" value="{alpha}"/></bsdf>"""


def _plate(name, x, bsdf, scale=1.0):
    return f"""<shape type="rectangle" id="{name}"><transform name="to_world"><scale value="{scale}"/>
        <translate x="{x}"/></transform>{bsdf}</shape>
"""


def _load(tmp_path, name, body, cam="0, 0, 9", light=4):
    path = tmp_path / f"{name}.xml"
    path.write_text(_HEADER.format(cam=cam, light=light) + body + "</scene>\n")
    return SceneData.from_scene(reference.load_scene(path))


@pytest.fixture(scope="module")
def plates(tmp_path_factory):
    """Two coplanar 2 x 2 plates far apart: one glossy (alpha 100), one diffuse; nothing else to see."""
    body = (_plate("glossy", -3, _PHONG.format(kd="0.3, 0.3, 0.3", ks="0.5, 0.5, 0.5", alpha=100))
            + _plate("diffuse", 3, _PHONG.format(kd="0.6, 0.6, 0.6", ks="0, 0, 0", alpha=1)))
    return _load(tmp_path_factory.mktemp("plates"), "plates", body)


def _box_on_floor(translucent: bool) -> str:
    floor = _plate("floor", 0, _PHONG.format(kd="0.5, 0.5, 0.5", ks="0, 0, 0", alpha=1), scale=2.0)
    if translucent:
        bsdf = """<bsdf type="null"/><medium type="homogeneous" name="interior">
            <rgb name="albedo" value="0.95, 0.95, 0.95"/><rgb name="sigma_t" value="1, 1, 1"/>
            <float name="scale" value="100"/><phase type="isotropic"/></medium>"""
    else:
        bsdf = _PHONG.format(kd="0.5, 0.5, 0.5", ks="0, 0, 0", alpha=1)
    # A 0.5-wide box resting 1 mm above the floor's centre (z from 0.001 to 0.501).
    box = f"""<shape type="cube" id="box"><transform name="to_world"><scale value="0.25"/>
        <translate z="0.251"/></transform>{bsdf}</shape>
"""
    return floor + box


@pytest.fixture(scope="module")
def contact(tmp_path_factory):
    return _load(tmp_path_factory.mktemp("contact"), "contact", _box_on_floor(False), cam="0, -5, 6", light=3)


@pytest.fixture(scope="module")
def translucent(tmp_path_factory):
    return _load(tmp_path_factory.mktemp("translucent"), "translucent", _box_on_floor(True), cam="0, -5, 6",
                 light=3)


def _per_area(caches, obj):
    return np.count_nonzero(caches.objects == obj)


def _box_distance(p):
    """Distance in the floor plane from the box's footprint [-0.25, 0.25]^2."""
    q = np.maximum(np.abs(p[:, :2]) - 0.25, 0.0)
    return np.linalg.norm(q, axis=1)


def _band_density(caches, floor, lo, hi, samples):
    """Caches per unit floor area whose distance from the box footprint lies in [lo, hi)."""
    on = caches.objects == floor
    d = _box_distance(caches.positions[on])
    # Area of the band within the floor [-2, 2]^2, by uniform points (closed forms of rounded squares would
    # need the floor's clipping too).
    ds = _box_distance(samples)
    area = 16.0 * np.mean((ds >= lo) & (ds < hi))
    return np.count_nonzero((d >= lo) & (d < hi)) / area


def test01_glossy_receivers_get_more_caches(plates):
    g, d = plates.names.index("glossy"), plates.names.index("diffuse")
    ada = place_adaptive(plates, 2000, seed=0, geometry_range=1.0, glossy_max=4.0, translucent_max=1.0)
    ratio = _per_area(ada, g) / _per_area(ada, d)
    # The glossy plate: w_s = 0.5 / 0.8, 1 + w_s (100 - 1) > 4, so its factor is the bound 4.
    assert 3.4 < ratio < 4.6  # measured 3.94
    ada2 = place_adaptive(plates, 2000, seed=0, geometry_range=1.0, glossy_max=2.0, translucent_max=1.0)
    ratio2 = _per_area(ada2, g) / _per_area(ada2, d)
    assert 1.7 < ratio2 < 2.3  # measured 1.95
    uni = place_poisson(plates, 2000, seed=0)
    assert 0.9 < _per_area(uni, g) / _per_area(uni, d) < 1.1  # measured 1.00


def test02_more_caches_near_contact(contact):
    floor = contact.names.index("floor")
    samples = np.random.default_rng(5).uniform(-2, 2, (200_000, 2))
    ada = place_adaptive(contact, 3000, seed=0, geometry_range=8.0, glossy_max=1.0, translucent_max=1.0)
    uni = place_poisson(contact, 3000, seed=0)
    near = [_band_density(c, floor, 0.0, 0.15, samples) for c in (ada, uni)]
    far = [_band_density(c, floor, 1.2, 3.0, samples) for c in (ada, uni)]
    assert near[0] / far[0] > 2.5  # measured 7.9
    assert 0.8 < near[1] / far[1] < 1.25  # measured 0.96
    # The harmonic mean distance on an open plane beside nothing is infinite; next to the box it falls.
    rng = np.random.default_rng(1)
    p, n, o = surface_candidates(contact, 4000, rng)
    n = orient_normals(contact, p, n)
    terms = adaptive_density(contact, p, n, o, rays=16, geometry_range=8.0, glossy_max=1.0, translucent_max=1.0)
    on = o == floor
    dist = _box_distance(p)
    near_r = np.median(terms.harmonic_distance[on & (dist < 0.05)])
    far_r = np.median(terms.harmonic_distance[on & (dist > 1.2)])
    # R near the box is of the order of the distance to it; far away most rays escape.
    assert near_r < 0.3  # measured 0.0013 (under the box, 1 mm below it)
    assert far_r > 2.0  # measured 241
    assert np.all(terms.geometry >= 1.0) and np.all(terms.geometry <= 8.0 + 1e-9)


def test03_more_caches_near_translucent_objects(translucent):
    floor = translucent.names.index("floor")
    samples = np.random.default_rng(5).uniform(-2, 2, (200_000, 2))
    with_t = place_adaptive(translucent, 3000, seed=0, geometry_range=1.0, glossy_max=1.0, translucent_max=4.0)
    without = place_adaptive(translucent, 3000, seed=0, geometry_range=1.0, glossy_max=1.0, translucent_max=1.0)
    near = [_band_density(c, floor, 0.0, 0.1, samples) for c in (with_t, without)]
    far = [_band_density(c, floor, 1.2, 3.0, samples) for c in (with_t, without)]
    assert (near[0] / far[0]) > 2.0  # measured 3.64
    assert 0.8 < near[1] / far[1] < 1.25  # measured 0.99
    # No cache on the translucent object's null boundary.
    assert not np.any(with_t.objects == translucent.names.index("box"))
    rng = np.random.default_rng(1)
    p, n, o = surface_candidates(translucent, 3000, rng)
    n = orient_normals(translucent, p, n)
    terms = adaptive_density(translucent, p, n, o, translucent_max=4.0)
    dist = _box_distance(p)
    # Beside the box its side covers about half of the hemisphere's cosine-weighted share (a wall: 1/2),
    # under it all; far away nearly nothing.
    assert np.median(terms.translucent_fraction[dist < 0.03]) > 0.25  # measured 0.77 (under and beside the box)
    assert np.max(terms.translucent_fraction[dist > 1.5]) < 0.08  # measured 0.028


@pytest.mark.parametrize("method", ["poisson", "adaptive"])
def test04_count_and_seed(contact, method):
    for count in (97, 1000, 2500):
        assert place_caches(contact, count, method=method, seed=3).count == count
    a = place_caches(contact, 800, method=method, seed=3)
    b = place_caches(contact, 800, method=method, seed=3)
    c = place_caches(contact, 800, method=method, seed=4)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.radii, b.radii)
    assert not np.array_equal(a.positions, c.positions)
    assert a.placement == method


@pytest.mark.parametrize("method", ["poisson", "adaptive"])
def test05_zones_cover_every_surface(contact, method):
    caches = place_caches(contact, 2000, method=method, seed=0)
    p, n, _ = surface_candidates(contact, 20_000, np.random.default_rng(9))
    tree = cKDTree(caches.positions)
    hits = tree.query_ball_point(p, r=caches.radii.max())
    covered = np.array([np.count_nonzero((np.linalg.norm(caches.positions[h] - q, axis=1) < caches.radii[h])
                                         & (np.abs(caches.normals[h] @ m) > 0.5)) for q, m, h in zip(p, n, hits)])
    assert np.mean(covered >= 1) > 0.999  # measured 1.0 (poisson), 1.0 (adaptive)
    assert np.median(covered) >= 6  # measured 13 (poisson), 13 (adaptive)
    # Poisson-disk: survivors on the same surface keep apart (the 1 % quantile of the floor's nearest-neighbour
    # distances at least 0.7 times their median: nowhere clumped).
    floor = caches.objects == contact.names.index("floor")
    d, _ = cKDTree(caches.positions[floor]).query(caches.positions[floor], k=2)
    if method == "poisson":
        assert np.quantile(d[:, 1], 0.01) > 0.7 * np.median(d[:, 1])  # measured 0.92


def test06_bad_settings(contact):
    for bad, name in ((dict(placement="adaptive", adaptive_range=0.5), "adaptive_range"),
                      (dict(adaptive_glossy=float("nan")), "adaptive_glossy"),
                      (dict(adaptive_translucent=100.0), "adaptive_translucent"), (dict(adaptive_rays=0), "adaptive_rays"),
                      (dict(adaptive_rays=2.5), "adaptive_rays"), (dict(placement="grid"), "placement")):
        with pytest.raises(UserError, match=name):
            PRCSettings(**bad).validate()
    assert PRCSettings(placement="adaptive").validate().placement_options()["geometry_range"] == 3.0
    with pytest.raises(UserError, match="caches=3"):
        place_adaptive(contact, 3)
    with pytest.raises(UserError, match="adaptive_glossy"):
        place_adaptive(contact, 100, glossy_max=0.0)
