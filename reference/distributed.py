"""Reference renders as tasks on a Dask cluster (DESIGN.md section 10; the cluster: :mod:`matedit.core.cluster`).

A reference render is a sequence of progressive passes with distinct seeds (:mod:`reference.render`): pass
``i`` of ``n_i`` samples renders with :func:`~reference.render.pass_seed` ``(seed, i)`` and does not depend
on any other pass. :func:`render_reference_stages_on` makes each pass one task:

1. **What is sent.** The client packs the scene file and every asset it references (meshes, textures:
   :class:`SceneBundle`, the files :func:`reference.scene.scene_hash` hashes) and sends it to the cluster
   once; each task gets the bundle, the resolution, the variant, the stages, the settings, its pass index
   and its spp. A worker writes the bundle into a private temporary folder (once per bundle), loads the scene
   and builds the integrators (once per scene and settings), and renders its pass
   (:func:`reference.render.render_pass`). No image is sent to a worker; each task returns its pass's stage
   images (float32, the pass mean) and its timings. (The bundle is the result of a task of its own, not
   scattered data, so that it survives the worker holding it: :meth:`~matedit.core.cluster.Cluster.share`.)
2. **The merge.** Results arrive in any order; the client buffers them and adds them to
   :class:`reference.render.PassSums` in pass-index order, the order of the in-process loop. Floating-point
   sums in the same order of the same pass images are the same bits, so the image (and both halves, and the
   noise estimate) equal :func:`reference.render.render_reference_stages` with the same seed and pass layout,
   whatever the number of workers or the order they finish in (``tests/test_distributed.py`` test01). The
   pass images themselves are the same because a pass is a pure function of the scene, the seed and the
   spp, and Dr.Jit's LLVM backend renders the same pixels with any thread count (test01 checks it too).
3. **Faults.** A worker that dies mid-pass loses only that task; the scheduler runs it again elsewhere and
   the re-run draws the same samples (same seed), so nothing is counted twice or lost: each index is added
   once. A task's :class:`~matedit.core.errors.UserError` (a scene a worker cannot load) reaches the client
   as itself. Interrupting the client cancels every pass not yet finished.

Task keys are content addresses (scene hash, resolution, variant, stages, settings, pass, code version):
two clients of one scheduler asking for the same passes at the same time share the tasks.

A time budget stops once the passes merged so far (in order) have spent it; a noise target stops after the
first odd pass that meets it; the passes still running are cancelled. Both results hold whole passes only
and are not reproducible (which passes finish in time depends on the machine), as in-process.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from matedit.core.cluster import Cluster, version_fingerprint

from .render import (ReferenceResult, ReferenceSettings, check_memory, check_stages, pass_layout, plan_passes,
                     render_pass, resume_passes)
from .scene import describe_scene, load_scene, scene_hash
from .variant import use_variant

__all__ = ["SceneBundle", "bundle_scene", "render_pass_task", "pass_task_keys", "render_reference_stages_on"]


@dataclass(frozen=True)
class SceneBundle:
    """A scene file and every file it references, as bytes: what a worker needs to load the scene.

    Attributes
    ----------
    scene : str
        The scene file's path inside the bundle (POSIX, relative).
    files : dict
        Path inside the bundle -> the file's bytes (the scene and its assets, with their relative layout,
        so the scene's relative asset paths resolve as they do on the client).
    digest : str
        :func:`reference.scene.scene_hash` of the scene: the worker checks its copy against it.
    """
    scene: str
    files: dict
    digest: str

    @property
    def nbytes(self) -> int:
        return sum(len(b) for b in self.files.values())


def bundle_scene(path) -> SceneBundle:
    """Pack the scene at ``path`` and its assets (:class:`UserError` for a missing one, as loading does)."""
    desc = describe_scene(path)
    scene_file = Path(desc.path).resolve()
    paths = [scene_file] + sorted({Path(a).resolve() for a in desc.assets})
    root = Path(os.path.commonpath([str(p.parent) for p in paths]))
    files = {p.relative_to(root).as_posix(): p.read_bytes() for p in paths}
    return SceneBundle(scene=scene_file.relative_to(root).as_posix(), files=files, digest=scene_hash(scene_file))


# --- on the worker -------------------------------------------------------------------------------------
_SCENES: dict = {}     # (digest, res, variant) -> mi.Scene, per worker process
_PLANS: dict = {}      # (digest, res, variant, stages, settings) -> plan
_KEEP = 4              # scenes (and their plans) a worker keeps loaded


def _materialise(bundle: SceneBundle) -> Path:
    """Write the bundle into this process's temporary folder (once) and return the scene file's path."""
    folder = Path(tempfile.gettempdir()) / f"matedit-scenes-{os.getpid()}" / bundle.digest
    scene = folder / bundle.scene
    if not scene.is_file():
        for rel, data in bundle.files.items():
            target = folder / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
    return scene


def _worker_plan(bundle: SceneBundle, res, variant: str, stages, settings: ReferenceSettings):
    key = (bundle.digest, tuple(res), variant)
    if key not in _SCENES:
        if len(_SCENES) >= _KEEP:
            _SCENES.clear()
            _PLANS.clear()
        _SCENES[key] = load_scene(_materialise(bundle), res=tuple(res))
    scene = _SCENES[key]
    pkey = key + (tuple(stages), settings.rr_depth, settings.max_depth)
    if pkey not in _PLANS:
        _PLANS[pkey] = plan_passes(scene, stages, settings)
    return scene, _PLANS[pkey]


def render_pass_task(bundle: SceneBundle, res, variant: str, stages, settings: dict, index: int, spp: int):
    """One pass on a worker: :func:`reference.render.render_pass` of the bundled scene (loaded once)."""
    use_variant(variant)
    s = ReferenceSettings(**settings)
    scene, plan = _worker_plan(bundle, res, variant, stages, s)
    return render_pass(scene, plan, index, spp, s.seed)


# --- on the client -------------------------------------------------------------------------------------
def pass_task_keys(digest: str, res, variant: str, stages, settings: ReferenceSettings, layout) -> list[str]:
    """The content-addressed task key of each pass (module docstring)."""
    ident = json.dumps({"scene": digest, "res": list(res), "variant": variant, "stages": list(stages),
                        "settings": asdict(settings), "code": version_fingerprint()}, sort_keys=True)
    h = hashlib.sha256(ident.encode()).hexdigest()[:20]
    return [f"matedit-reference-pass-{h}-{i}-{n}" for i, n in enumerate(layout)]


def render_reference_stages_on(cluster: Cluster, scene_path, stages, settings: ReferenceSettings | None = None, *,
                               res: tuple[int, int] | None = None, variant: str | None = None,
                               progress: bool = True, passes=None, checkpoint=None) -> dict[str, ReferenceResult]:
    """:func:`reference.render.render_reference_stages` of the scene file at ``scene_path``, its passes run as
    tasks on ``cluster`` and merged in pass order: the same result, bitwise (module docstring).

    Parameters
    ----------
    cluster : matedit.core.cluster.Cluster
    scene_path : str or Path
        The scene's XML file (it and its assets are sent to the workers).
    stages, settings, passes
        As :func:`reference.render.render_reference_stages`.
    res : (int, int), optional
        Film size; default the scene's.
    variant : str, optional
        Mitsuba variant of the client and every worker (default as :func:`reference.use_variant`).
    progress : bool
        A bar of passes done / total.
    checkpoint : object, optional
        As :func:`reference.render.render_reference_stages`: the passes an interrupted run kept are not
        submitted again, the merged ones are kept as they come (and on an interrupt); the same image bitwise.

    Returns
    -------
    dict
        stage -> :class:`~reference.render.ReferenceResult`; its ``timings`` add ``cluster``: workers, tasks,
        bytes sent (the bundle, once) and received per task.

    Raises
    ------
    UserError
        As in-process (checked on the client before any task), and for a worker's version mismatch.
    """
    settings = (settings or ReferenceSettings()).validate()
    stages = check_stages(stages)
    variant = use_variant(variant)
    layout = pass_layout(settings, passes)
    scene = load_scene(scene_path, res=res)                       # bad scene or stage: refused at the door
    plan = plan_passes(scene, stages, settings)
    method = plan.method
    width, height = (int(v) for v in scene.sensors()[0].film().crop_size())
    check_memory(plan, layout, width, height)        # the client's own images; each worker holds one pass
    bundle = bundle_scene(scene_path)
    del scene

    sums, saver = resume_passes(checkpoint, stages, settings, layout)
    t_start = time.perf_counter() - sum(sums.pass_times)
    remote = cluster.share(bundle, key=f"matedit-scene-{bundle.digest}-{version_fingerprint()['source']}")
    keys = pass_task_keys(bundle.digest, (width, height), variant, stages, settings, layout)
    futures = [cluster.submit(render_pass_task, remote, (width, height), variant, stages, asdict(settings), i, n,
                              key=k) for (i, n), k in zip(enumerate(layout), keys) if i >= sums.passes]
    waiting: dict = {}
    result_bytes = 0
    done = False
    try:
        for _, p in cluster.as_completed(futures, label=f"reference {'+'.join(stages)} passes",
                                         progress=progress):
            waiting[p.index] = p
            result_bytes += sum(img.nbytes for img in p.images.values())
            while sums.passes in waiting:                              # merge in pass order only
                sums.add(waiting.pop(sums.passes))
                saver.after_pass(sums, last=sums.passes == len(layout))
                over_budget = (settings.time_budget_s is not None and sums.passes >= 2
                               and time.perf_counter() - t_start > settings.time_budget_s)
                if sums.below_noise_target() or over_budget:
                    done = True
                    break
            if done:
                break
    except KeyboardInterrupt:
        saver.save(sums)                                # the passes merged so far: a re-run goes on from them
        raise
    results = sums.results(method, time.perf_counter() - t_start, width, height)
    info = {"workers": len(cluster.workers), "tasks": len(futures), "passes_merged": sums.passes,
            "bundle_bytes": bundle.nbytes, "result_bytes_per_task": result_bytes // max(1, len(futures))}
    for r in results.values():
        r.timings["cluster"] = dict(info)
    return results

