"""``render-envmap`` series over Dask, and the keys that let any series resume.

A frame's key is a hash of everything that decides its pixels (the command's options but its outputs
and reporting, the identity of its model and cloud files, its sun); it is recorded in the EXR, so that
``--resume`` keeps a frame whose file holds the same key and renders the others. With ``--workers`` or
``--scheduler`` the frames to render go to Dask workers in chunks; each worker builds its sky model
once per chunk from the same specification as the command.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from skytool.archive.run import digest, file_identity

#: Options that do not change a frame's pixels (outputs, reporting, scheduling).
NOT_IN_KEY = frozenset({"output", "preview", "table", "verbose", "progress", "resume", "workers", "scheduler",
                        "chunk", "exposure", "allow_outside_paths", "scene"})  # fmt: skip


def settings_key(params: dict[str, Any]) -> str:
    """The hash of a render's settings (its merged options, and its model and cloud files' identity)."""
    fields = {k: v for k, v in params.items() if k not in NOT_IN_KEY}
    fields["clouds"] = [file_identity(f) for f in params.get("clouds") or ()]
    model = str(params.get("model", ""))
    if Path(model).is_file():
        fields["model"] = file_identity(model)
    return digest(fields)


def frame_keyer(params: dict[str, Any]) -> Callable[[Any], str]:
    base = settings_key(params)

    def key(frame: Any) -> str:
        sun = frame.sun
        ident = [base, frame.index, round(sun.elevation_deg, 9), round(sun.azimuth_deg, 9),
                 sun.time.isoformat() if sun.time else None]  # fmt: skip
        return digest(ident)

    return key


def make_sky_source(spec: dict[str, Any]) -> Callable[[Any], Any]:
    """``sun -> sky`` from a specification (model, turbidity, albedo, allow_extrapolation, sky_scale,
    sun_scale, sun_size): the command's and every worker's."""
    from skytool.sky import analytic_sky_source, check_scales, model_kind, scaled_sky

    if model_kind(spec["model"]) == "neural":
        # The neural stack (onnxruntime, the ONNX export) loads only for a neural model.
        from skytool.neural.runtime import neural_sky_source

        base = neural_sky_source(spec["model"], spec["turbidity"], spec["albedo"], spec["allow_extrapolation"])
    else:
        base = analytic_sky_source(spec["model"], spec["turbidity"], spec["albedo"])
    scales = (spec["sky_scale"], spec["sun_scale"], spec["sun_size"])
    if scales == (1.0, 1.0, None):
        return base
    check_scales(*scales)
    return lambda sun: scaled_sky(base(sun), *scales)


def _render_chunk(frames: list[Any], payload: tuple[Any, dict[str, Any], Any]) -> list[dict[str, Any]]:
    """The task: render and write ``frames``; their metadata (with the frame index) as rows."""
    from skytool.render.frames import render_frame, write_frame

    request, spec, exposure = payload
    sky_for = make_sky_source(spec)
    rows = []
    for frame in frames:
        result = render_frame(request, sky_for(frame.sun), frame.sun, frame.output)
        write_frame(request, frame, result, exposure)
        rows.append({"index": frame.index, "metadata": frame.metadata})
    return rows


def render_distributed(
    request: Any,
    suns: Sequence[Any],
    spec: dict[str, Any],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    chunk: int | None = None,
    done: Callable[[Any], dict[str, Any] | None] | None = None,
    on_frame: Callable[[Any, Any], None] | None = None,
    on_skip: Callable[[Any, str], None] | None = None,
    progress: bool = True,
) -> list[Any]:
    """:func:`skytool.render.frames.render_frames` with the frames rendered on Dask workers."""
    from skytool.archive.engine import run_tasks
    from skytool.io.preview import auto_exposure
    from skytool.render.frames import key_frame, render_frame, series_frames, write_frame

    frames = series_frames(request, suns, on_skip)
    kept = {f.index: meta for f in frames if done is not None and (meta := done(f)) is not None}
    exposure: Any = request.exposure
    if exposure == "series":  # the key frame first, here: its exposure is every preview's
        key = key_frame(request, frames)
        if key.index in kept and "preview_exposure_ev" in kept[key.index]:
            exposure = float(kept[key.index]["preview_exposure_ev"])
        else:
            result = render_frame(request, make_sky_source(spec)(key.sun), key.sun, key.output)
            exposure = auto_exposure(result.pixels)
            write_frame(request, key, result, exposure)
            kept[key.index] = key.metadata
    for frame in frames:
        if frame.index in kept:
            frame.metadata = kept[frame.index]
    pending = [f for f in frames if f.index not in kept]
    if pending:
        remote = replace(request, progress=None)
        rows, _ = run_tasks(_render_chunk, pending, (remote, spec, exposure), workers=workers,
                            scheduler=scheduler, chunk=chunk or 1, progress=progress, label="frames")  # fmt: skip
        by_index = {r["index"]: r["metadata"] for r in rows}
        for frame in pending:
            frame.metadata = by_index[frame.index]
    if on_frame is not None:
        for frame in frames:
            on_frame(frame, None)
    return frames
