"""Output paths of the rendering commands: where an image, its preview and its sidecar go, refused before
any work when they exist or cannot be written, and written all-or-none (DESIGN.md sections 5 and 7)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from matedit.core.errors import UserError
from matedit.core.imageio import all_or_none, write_exr, write_json, write_png

__all__ = ["output_paths", "check_folder_writable", "check_outputs", "write_image_outputs"]


def output_paths(output: str | None, scene: Path, method: str, stage: str) -> dict[str, Path]:
    """EXR, PNG and JSON paths of one render (the PNG and JSON beside the EXR)."""
    exr = Path(output) if output else Path("out") / f"{scene.stem}_{method}_{stage}.exr"
    if exr.suffix.lower() != ".exr":
        raise UserError(f"-o {exr}", "the output must be an .exr file", f"write e.g. -o {exr.with_suffix('.exr')}")
    return {"exr": exr, "png": exr.with_suffix(".png"), "json": exr.with_suffix(".json")}


def check_folder_writable(output: Path, folder: Path) -> None:
    """Refuse ``output`` before any work unless ``folder`` (or, where it does not exist yet, its nearest
    existing parent) is a folder in which files and folders can be created: tried with a temporary folder,
    removed at once (permission bits alone do not tell: root may "write" to /proc, which creates nothing)."""
    probe = folder
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise UserError(output, f"cannot be written ({probe} is not a writable folder)",
                        "choose an output in a folder you can write to")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".matedit-probe-", dir=probe))
    except OSError as exc:
        raise UserError(output, f"cannot be written (nothing can be created in {probe}: "
                        f"{exc.strerror or type(exc).__name__})", "choose an output in a folder you can write to") from None


def check_outputs(paths: dict[str, Path], *, overwrite: bool) -> None:
    """Refuse before any work when an output exists (without --overwrite) or its folder is unwritable."""
    for p in paths.values():
        if p.exists() and not overwrite:
            raise UserError(p, "already exists", "pass --overwrite to replace it, or choose another -o")
        check_folder_writable(p, p.parent if str(p.parent) else Path("."))


def write_image_outputs(paths, image, sidecar, *, exposure=1.0, channels=None) -> None:
    """Write EXR + PNG + JSON; each atomically, and none left behind if any fails."""
    paths["exr"].parent.mkdir(parents=True, exist_ok=True)
    with all_or_none() as keep:
        keep(write_exr(paths["exr"], image, channels=channels))
        keep(write_png(paths["png"], image, exposure=exposure))
        keep(write_json(paths["json"], sidecar))
