"""On-disk cache of converged references (DESIGN.md section 4).

A reference is keyed by a content hash of everything that determines its pixels: the scene's content hash
(:func:`reference.scene.scene_hash`: the XML and every asset it references), the stage, the resolution,
spp, seed, pass layout and path-depth settings, the Mitsuba variant, and the integrator version
(:data:`reference.integrators.INTEGRATOR_VERSION` and Mitsuba's version). Editing the scene or a mesh,
or changing any of these, misses the cache; nothing has to be invalidated by hand.

Each entry is two files in the cache folder (:func:`cache_dir`: ``$MATEDIT_CACHE`` if set; in a source
checkout ``<checkout>/.cache/references``, gitignored; for an installed package the user's cache folder,
``platformdirs.user_cache_dir("matedit")/references``, e.g. ``~/.cache/matedit/references`` on Linux): ``<key>.npz`` (``image``, ``half_a``, ``half_b``, float32 HxWx3) and ``<key>.json`` (the
result's metadata, the key's inputs and ``npz_sha256``, the SHA-256 of the npz). Both are written atomically
(a temporary file in the same folder, then ``os.replace``), the JSON last: an entry exists once its JSON
does, so a reader never sees a partial one and concurrent writers of the same key just replace each other's
identical result. A write that fails (a full disk) leaves neither file.

**Corruption.** Every read checks the npz against ``npz_sha256``
(:func:`matedit.core.imageio.verify_sha256`); a truncated file or a flipped byte, or an entry that cannot
be read, is a miss with a warning ("cached reference KEY is corrupted (hash mismatch); rendering it
again"), and the entry is rendered and replaced. (Entries written before the checksum existed are read
unchecked.)

**Interrupted renders.** A miss rendered in-process keeps its completed passes in ``<key>.partial.npz``
(:class:`PassCheckpoint`; ``key`` of the render's inputs and stages): after a pass (as often as saving
costs at most a tenth of the render) and on Ctrl-C / SIGTERM. The next run of the same render -- whoever
holds the claim next -- goes on from them, and its image is the same bits as an uninterrupted one (the
float64 sums of the passes are restored and the next passes added in order). The checkpoint is deleted once
the entry is stored. ``matedit render --method reference`` keeps its passes the same way
(:func:`render_checkpoint`), on a cluster too (the passes merged in order are what is kept).

On a miss for a surface scene, every depth-split stage comes out of the same passes at no extra cost, so
all four (``direct``, ``indirect1``, ``indirect``, ``full``) are stored.

**One render per entry.** A miss *claims* the entry before rendering: an exclusive ``flock`` on
``<key>.lock`` in the cache folder (present while the entry is being rendered) (processes sharing the folder, on one host or a shared file system),
and on a Dask cluster also the cluster-wide lock of the key (clients of one scheduler). Whoever waited for
the claim looks again and finds the entry the holder stored; so two clients, or a client and a worker, never
render the same entry twice. A holder that dies releases both (the kernel drops its ``flock``; the scheduler
drops a lost client's lock).

**On a cluster** (``cluster=`` or the active one of :func:`matedit.core.cluster.open_cluster`) the passes
of a miss run as tasks (:func:`reference.distributed.render_reference_stages_on`): the stored image is the
same, bitwise, as the in-process one, so an entry does not record where it was rendered.

Regenerate from the command line, see where the cache is, or clear it::

    python -m reference.cache scenes/cornell.xml --stage full --res 256x256 --spp 1024 --regenerate
    python -m reference.cache --where
    python -m reference.cache --clear
"""
from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import json
import os
import sys
import time
import warnings
import zipfile
from dataclasses import asdict, fields
from pathlib import Path

import mitsuba as mi
import numpy as np
import platformdirs

from matedit.core import stages as stage_table
from matedit.core.cluster import Cluster, active_cluster
from matedit.core.errors import UserError
from matedit.core.imageio import all_or_none, atomic_write, file_sha256, verify_sha256

from .distributed import render_reference_stages_on
from .integrators import INTEGRATOR_VERSION
from .render import STAGES, PassSums, ReferenceResult, ReferenceSettings, render_reference_stages
from .scene import describe_scene, load_scene, parse_resolution, scene_hash
from .variant import use_variant

__all__ = ["cache_dir", "clear_cache", "cache_key", "cached_reference", "find_cached_reference", "claim_entry",
           "PassCheckpoint", "render_checkpoint", "CACHE_FORMAT"]

#: Bumped when the layout of the stored files changes.
CACHE_FORMAT = 1

_REPO_ROOT = Path(__file__).resolve().parents[1]
#: Stages one depth-split render produces together.
_DEPTHSPLIT_STAGES = stage_table.names(where=lambda s: s.reference == "depthsplit")


def cache_dir() -> Path:
    """The cache folder: ``$MATEDIT_CACHE`` if set; ``<checkout>/.cache/references`` when matedit runs from a
    source checkout (a ``pyproject.toml`` beside the packages); else the user's cache folder
    (``platformdirs.user_cache_dir("matedit")/references``), never inside an installed package."""
    env = os.environ.get("MATEDIT_CACHE")
    if env:
        return Path(env)
    if (_REPO_ROOT / "pyproject.toml").is_file() and (_REPO_ROOT / "reference").is_dir():
        return _REPO_ROOT / ".cache" / "references"
    return Path(platformdirs.user_cache_dir("matedit")) / "references"


def clear_cache() -> tuple[Path, int]:
    """Delete every cached reference (the entries only: ``*.npz`` and ``*.json`` of this cache's layout).

    Returns the folder and the number of entries removed."""
    folder = cache_dir()
    removed = 0
    if folder.is_dir():
        for meta in folder.glob("*.json"):
            meta.unlink(missing_ok=True)         # JSON first: an entry exists once its JSON does
            folder.joinpath(meta.stem + ".npz").unlink(missing_ok=True)
            removed += 1
        for orphan in folder.glob("*.npz"):
            orphan.unlink(missing_ok=True)
        for lock in folder.glob("*.lock"):
            lock.unlink(missing_ok=True)
        for partial in folder.glob("*.partial.npz"):
            partial.unlink(missing_ok=True)
    return folder, removed


def _key_inputs(scene_hash: str, stage: str, res: tuple[int, int], settings: ReferenceSettings,
                variant: str) -> dict:
    return {
        "format": CACHE_FORMAT, "scene_hash": scene_hash, "stage": stage, "res": [int(res[0]), int(res[1])],
        "spp": settings.spp, "pass_spp": settings.pass_spp, "seed": settings.seed,
        "rr_depth": settings.rr_depth, "max_depth": settings.max_depth, "variant": variant,
        "integrator_version": INTEGRATOR_VERSION, "mitsuba_version": mi.__version__,
    }


def cache_key(inputs: dict) -> str:
    """SHA-256 (24 hex digits) of the canonical JSON of the key's inputs."""
    text = json.dumps(inputs, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then ``os.replace`` it onto ``path``."""
    with atomic_write(path) as tmp:
        write(tmp)


def _store(folder: Path, key: str, inputs: dict, result: ReferenceResult) -> None:
    """Write entry ``key``: the npz, then the JSON holding the npz's SHA-256 (checked by :func:`_load`); a
    failure of either (a full disk) removes both, so no entry is left half-written."""
    folder.mkdir(parents=True, exist_ok=True)
    meta = {k: v for k, v in asdict(result).items() if k not in ("image", "half_a", "half_b")}
    meta["key"], meta["inputs"] = key, inputs

    def write_npz(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, image=result.image, half_a=result.half_a, half_b=result.half_b)
        meta["npz_sha256"] = file_sha256(tmp)

    def write_json(tmp):
        Path(tmp).write_text(json.dumps(meta, indent=2, sort_keys=True, default=_json_default))

    with all_or_none() as keep:
        _atomic_write(keep(folder / f"{key}.npz"), write_npz)
        _atomic_write(keep(folder / f"{key}.json"), write_json)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _load(folder: Path, key: str, *, warn: bool = True) -> ReferenceResult | None:
    """Entry ``key``, or None for a miss. An entry whose npz does not match the SHA-256 its JSON stores
    (truncated, a flipped byte), or that cannot be read, is a miss with a warning: it is rendered again and
    replaced. (Entries written before the checksum existed are read unchecked, as before.)"""
    meta_path, npz_path = folder / f"{key}.json", folder / f"{key}.npz"

    def _corrupted(why: str) -> None:
        if warn:
            warnings.warn(f"cached reference {key} is corrupted ({why}); rendering it again", stacklevel=3)

    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        return None                                  # a miss: no entry
    except (OSError, ValueError) as exc:
        _corrupted(f"its JSON is unreadable: {exc}")
        return None
    if "npz_sha256" in meta:
        why = verify_sha256(npz_path, meta["npz_sha256"])
        if why is not None:
            _corrupted(why)
            return None
    try:
        with np.load(npz_path) as data:
            arrays = {k: data[k].astype(np.float32) for k in ("image", "half_a", "half_b")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        _corrupted(f"unreadable data: {type(exc).__name__}")
        return None
    names = {f.name for f in fields(ReferenceResult)}
    kwargs = {k: v for k, v in meta.items() if k in names}
    kwargs["half_spp"] = tuple(kwargs.get("half_spp", (0, 0)))
    return ReferenceResult(**kwargs, **arrays)


class PassCheckpoint:
    """The completed passes of a reference render, kept beside the cache entries so that an interrupted run
    (Ctrl-C, SIGTERM, a lost machine) goes on from them (``checkpoint=`` of
    :func:`reference.render.render_reference_stages`).

    One file, ``<key>.partial.npz`` (``key``: :func:`cache_key` of the render's inputs and its stages),
    written atomically: the float64 running sums of each stage's halves
    (:meth:`reference.render.PassSums.state`), and as JSON the pass count, timings and the key's inputs.
    :meth:`load` takes it only if the inputs, the stages and the sizes of the passes done all match, so the
    resumed image is the same bits as an uninterrupted render's. The caller deletes it (:meth:`discard`) once
    the result is stored.
    """

    def __init__(self, folder: Path, inputs: dict):
        self.inputs = dict(inputs)
        self.key = cache_key(self.inputs)
        self.path = Path(folder) / f"{self.key}.partial.npz"
        self._warned = False

    def load(self, stages, settings: ReferenceSettings, layout) -> PassSums | None:
        """The sums of an earlier run of this render, or None (none, another render's, or unreadable)."""
        try:
            with np.load(self.path, allow_pickle=False) as data:
                meta = json.loads(str(data["_meta"]))
                arrays = {k: data[k] for k in data.files if k != "_meta"}
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            warnings.warn(f"the checkpoint {self.path.name} of an interrupted render is unreadable "
                          f"({type(exc).__name__}); rendering from the first pass", stacklevel=2)
            return None
        done = len(meta.get("pass_spps", []))
        if (meta.get("inputs") != self.inputs or meta.get("stages") != list(stages)
                or meta["pass_spps"] != list(layout[:done]) or not 0 < done < len(layout)):
            return None
        return PassSums.restore(settings, arrays, meta)

    def save(self, sums: PassSums) -> None:
        """Keep ``sums`` (atomically). A checkpoint that cannot be written (a full disk) is skipped with one
        warning: the render goes on, it only could not be resumed."""
        arrays, meta = sums.state()
        meta["inputs"] = self.inputs
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_write(self.path) as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, _meta=np.array(json.dumps(meta, default=_json_default)), **arrays)
        except (UserError, OSError) as exc:
            if not self._warned:
                warnings.warn(f"cannot keep a checkpoint of the render's passes ({exc}); an interrupted run "
                              "will start again from the first pass", stacklevel=2)
                self._warned = True

    def discard(self) -> None:
        """Delete the checkpoint (its render is stored, or written)."""
        self.path.unlink(missing_ok=True)


def _render_inputs(scene_hash: str, stages, res, settings: ReferenceSettings, variant: str) -> dict:
    inputs = _key_inputs(scene_hash, "", res, settings, variant)
    del inputs["stage"]
    return {**inputs, "stages": list(stages), "checkpoint": 1}


def render_checkpoint(scene_path, stages, res, settings: ReferenceSettings, variant: str) -> PassCheckpoint | None:
    """The checkpoint of a render of ``stages`` of the scene at ``scene_path`` (in the cache folder), for
    renders outside the cache (``matedit render --method reference``); None for a render that stops on a
    time budget or noise target (which passes it holds depends on the machine, so it cannot be resumed)."""
    if settings.time_budget_s is not None or settings.target_noise_relmse is not None:
        return None
    return PassCheckpoint(cache_dir(), _render_inputs(scene_hash(Path(scene_path)), stages, res, settings, variant))


def _load_scene(scene_path: Path, res):
    return load_scene(scene_path, res=res)


@contextlib.contextmanager
def claim_entry(folder: Path, key: str, cluster: Cluster | None = None):
    """Hold the claim of cache entry ``key`` for the ``with`` block (module docstring, "One render per
    entry"): an exclusive ``flock`` of ``folder/<key>.lock``, and the cluster's lock of the key if given.

    The holder deletes the lock file before it lets go, so an entry stays two files; a waiter that then
    holds the lock of a deleted file sees that the path is gone or another file and tries again."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key}.lock"
    while True:
        handle = open(path, "a+")
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            if os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        handle.close()
    try:
        with cluster.claim(f"matedit-reference-{key}") if cluster is not None else contextlib.nullcontext():
            yield
    finally:
        path.unlink(missing_ok=True)
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


def _entry(scene_path, stage, res, spp, seed, variant, settings):
    """Check the arguments of :func:`cached_reference` and compute its entry's key (the scene is loaded only
    when ``res`` is None, to read its film size)."""
    if stage not in STAGES:
        raise UserError(f"--stage {stage}", "there is no reference for this stage",
                        f"use one of {', '.join(STAGES)}")
    variant = use_variant(variant)
    base = settings or ReferenceSettings()
    if base.time_budget_s is not None or base.target_noise_relmse is not None:
        raise UserError("settings", "a cached reference cannot stop on a time budget or noise target",
                        "give a fixed spp (and no time_budget_s / target_noise_relmse)")
    settings = ReferenceSettings(**{**asdict(base), "spp": int(spp), "seed": int(seed)}).validate()
    scene_path = Path(scene_path)
    shash = scene_hash(scene_path)
    scene = None
    if res is None:
        scene = _load_scene(scene_path, None)
        res = tuple(int(v) for v in scene.sensors()[0].film().crop_size())
    inputs = _key_inputs(shash, stage, res, settings, variant)
    return variant, settings, scene_path, shash, scene, res, inputs, cache_key(inputs)


def find_cached_reference(scene_path, stage: str, *, res: tuple[int, int] | None, spp: int, seed: int = 0,
                          variant: str | None = None, settings: ReferenceSettings | None = None,
                          ) -> ReferenceResult | None:
    """The entry :func:`cached_reference` would return with these arguments if it is in the cache, else None
    (nothing is rendered: for a caller that chooses among cached sample counts)."""
    *_, key = _entry(scene_path, stage, res, spp, seed, variant, settings)
    return _load(cache_dir(), key)


def cached_reference(scene_path, stage: str, *, res: tuple[int, int] | None, spp: int, seed: int = 0,
                     variant: str | None = None, regenerate: bool = False, progress: bool = True,
                     settings: ReferenceSettings | None = None, cluster: Cluster | None = None) -> ReferenceResult:
    """The reference image of a stage, from the cache or rendered (and stored) on a miss.

    Parameters
    ----------
    scene_path : str or Path
        The scene's XML file.
    stage : str
        One of :data:`reference.render.STAGES`.
    res : (int, int) or None
        Film size (width, height); None = the scene's own.
    spp : int
        Samples per pixel.
    seed : int
        Seed (default 0).
    variant : str, optional
        Mitsuba variant (default as :func:`reference.use_variant`).
    regenerate : bool
        Render and overwrite even when cached (default False).
    progress : bool
        Progress bar while rendering (default True).
    settings : ReferenceSettings, optional
        Other settings (``pass_spp``, ``rr_depth``, ``max_depth``); its ``spp`` and ``seed`` are replaced
        by the arguments. A time budget or noise target is refused: a cached reference must be
        reproducible from its key.
    cluster : matedit.core.cluster.Cluster, optional
        Render a miss's passes on this Dask cluster; default the active one
        (:func:`matedit.core.cluster.active_cluster`), else in-process. The image is the same either way.

    Returns
    -------
    ReferenceResult
        Its ``timings`` are those of the render that produced it.

    Raises
    ------
    UserError
        For a bad scene, stage or setting.
    """
    variant, settings, scene_path, shash, scene, res, inputs, key = _entry(scene_path, stage, res, spp, seed, variant,
                                                                           settings)
    folder = cache_dir()
    cluster = cluster if cluster is not None else active_cluster()
    if not regenerate:
        hit = _load(folder, key)
        if hit is not None:
            return hit

    with claim_entry(folder, key, cluster):
        if not regenerate:
            hit = _load(folder, key, warn=False)      # stored by whoever held the claim before us
            if hit is not None:
                return hit
        media = describe_scene(scene_path).has_media
        stages = [stage] if media or stage not in _DEPTHSPLIT_STAGES else list(_DEPTHSPLIT_STAGES)
        t0 = time.perf_counter()
        checkpoint = PassCheckpoint(folder, _render_inputs(shash, stages, res, settings, variant))
        if cluster is not None:
            results = render_reference_stages_on(cluster, scene_path, stages, settings, res=res, variant=variant,
                                                 progress=progress, checkpoint=checkpoint)
        else:
            if scene is None:
                scene = _load_scene(scene_path, res)
            results = render_reference_stages(scene, stages, settings, progress=progress, checkpoint=checkpoint)
        for s, result in results.items():
            s_inputs = _key_inputs(shash, s, res, settings, variant)
            _store(folder, cache_key(s_inputs), s_inputs, result)
        checkpoint.discard()
        if progress:
            print(f"reference cache: rendered {key} ({'+'.join(stages)}, {res[0]}x{res[1]}, {settings.spp} spp) in "
                  f"{time.perf_counter() - t0:.1f} s (pid {os.getpid()})", file=sys.stderr)
    return results[stage]


def main(argv=None) -> int:
    """``python -m reference.cache``: render (or fetch) a cached reference and print where it is."""
    p = argparse.ArgumentParser(prog="python -m reference.cache", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scene", nargs="?", help="scene XML file")
    p.add_argument("--stage", choices=STAGES, default="full", help="reference stage")
    p.add_argument("--res", default=None, metavar="WxH", help="film size (default: the scene's)")
    p.add_argument("--spp", type=int, default=ReferenceSettings.spp, help="samples per pixel")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT or llvm_ad_rgb)")
    p.add_argument("--regenerate", action="store_true", help="render even if cached, replacing the entry")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--where", action="store_true", help="print the cache folder and exit")
    p.add_argument("--clear", action="store_true", help="delete every cached reference and exit")
    args = p.parse_args(argv)
    if args.where:
        print(cache_dir())
        return 0
    if args.clear:
        folder, n = clear_cache()
        print(f"removed {n} cached references from {folder}")
        return 0
    if args.scene is None:
        p.error("give a SCENE (or --where / --clear)")
    try:
        res = parse_resolution(args.res) if args.res else None
        r = cached_reference(args.scene, args.stage, res=res, spp=args.spp, seed=args.seed,
                             variant=args.variant, regenerate=args.regenerate, progress=not args.no_progress)
    except UserError as exc:
        print(f"reference.cache: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.stage}: {r.image.shape[1]}x{r.image.shape[0]}, {r.spp} spp, noise relMSE "
          f"{r.noise_relmse:.2e} (cache: {cache_dir()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
