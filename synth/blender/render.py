"""Cycles settings and one-frame rendering into numpy arrays (RGB, planar depth, normals, ids)."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from slam_core.errors import BlendslamError
from slam_core.io.exr import read_exr_channels
from synth.effects import srgb8

class RenderError(BlendslamError):
    pass


#: depth at or beyond this (Cycles writes 1e10 for the background) is "no surface"
BACKGROUND_DEPTH = 1e9


@dataclass
class RenderSettings:
    samples: int = 16
    denoise: bool = True
    max_bounces: int = 4
    threads: int = 0          # 0: all cores
    seed: int = 0

    @staticmethod
    def preset(name: str, samples: int | None = None, denoise: bool | None = None, seed: int = 0) -> "RenderSettings":
        if name == "fast":
            s = RenderSettings(samples=4, denoise=True, max_bounces=2, seed=seed)
        elif name == "standard":
            s = RenderSettings(samples=16, denoise=True, max_bounces=4, seed=seed)
        else:
            raise ValueError(f"unknown render preset {name!r} (standard, fast)")
        if samples is not None:
            s.samples = samples
        if denoise is not None:
            s.denoise = denoise
        return s


def configure(scene: bpy.types.Scene, rs: RenderSettings) -> None:
    """The project's Cycles settings (the look of a generated scene) plus the data passes and output."""
    c = scene.cycles
    configure_output(scene, samples=rs.samples, denoise=rs.denoise, seed=rs.seed, threads=rs.threads)
    c.use_adaptive_sampling = rs.samples > 8
    c.use_animated_seed = False
    if rs.denoise:
        c.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        c.denoising_prefilter = "FAST"
    c.max_bounces = rs.max_bounces
    c.diffuse_bounces = min(2, rs.max_bounces)
    c.glossy_bounces = min(2, rs.max_bounces)
    c.transmission_bounces = min(2, rs.max_bounces)
    c.transparent_max_bounces = 4
    c.volume_bounces = 0
    c.caustics_reflective = False
    c.caustics_refractive = False
    c.blur_glossy = 1.0
    # Few lights: the light tree costs more than it saves here (~20% per frame, measured).
    c.use_light_tree = False
    # Fast GI: indirect light past the first bounce is approximated by ambient occlusion, which
    # cuts render time by ~40% at 16 spp with no visible change in these diffuse scenes.
    c.use_fast_gi = rs.max_bounces > 2
    c.fast_gi_method = "REPLACE"
    c.ao_bounces_render = 1
    scene.world.light_settings.distance = 2.0
    c.sample_clamp_indirect = 10.0
    r = scene.render
    r.dither_intensity = 0.0
    r.film_transparent = False
    vs = scene.view_settings
    scene.display_settings.display_device = "sRGB"
    vs.view_transform = "Standard"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0


def configure_output(scene: bpy.types.Scene, samples: int | None = None, denoise: bool | None = None,
                     seed: int | None = None, threads: int = 0) -> None:
    """What every render of ours needs, whatever the scene's own look: Cycles on the CPU, the data
    passes (depth, normals, object index) of one view layer in a multilayer EXR, no compositing; and the
    samples / denoising / seed given (None: the scene's own)."""
    r = scene.render
    r.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    for attr, value in (("samples", samples), ("seed", seed), ("use_denoising", denoise)):
        if value is not None:
            setattr(c, attr, value)
    if c.use_denoising:
        c.denoiser = "OPENIMAGEDENOISE"
    r.use_persistent_data = True
    r.threads_mode = "FIXED" if threads else "AUTO"
    if threads:
        r.threads = threads
    r.use_compositing = False
    r.use_sequencer = False
    vl = render_layer(scene)
    for other in scene.view_layers:
        other.use = other == vl
    vl.use_pass_combined = True
    vl.use_pass_z = True
    vl.use_pass_normal = True
    vl.use_pass_object_index = True
    im = r.image_settings
    im.media_type = "MULTI_LAYER_IMAGE"
    im.file_format = "OPEN_EXR_MULTILAYER"
    im.color_depth = "32"
    im.exr_codec = "ZIP"


def render_layer(scene: bpy.types.Scene) -> bpy.types.ViewLayer:
    """The one view layer we render: the first that the scene renders (else its first)."""
    return next((vl for vl in scene.view_layers if vl.use), scene.view_layers[0])


@dataclass
class RenderedFrame:
    rgb: np.ndarray        # [H, W, 3] uint8 sRGB
    depth: np.ndarray      # [H, W] float32, planar z in metres, 0 = no surface
    normal_world: np.ndarray  # [H, W, 3] float32, world frame, 0 = no surface
    instance: np.ndarray   # [H, W] uint16
    rgb_linear: np.ndarray | None = None  # [H, W, 3] float32 linear light (the Combined pass)


@contextmanager
def stdout_silenced():
    """File descriptor 1 to /dev/null (Blender's C code prints there; our own progress bar is on stderr)."""
    sys.stdout.flush()
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def _quiet_render(scene):
    """Render with Cycles' per-tile chatter on stdout silenced."""
    with stdout_silenced():
        result = bpy.ops.render.render(write_still=True, scene=scene.name)
    if result != {"FINISHED"}:
        raise RenderError(f"Cycles did not finish the frame ({', '.join(sorted(result))})")


def render_frame(scene: bpy.types.Scene, tmp_exr: Path) -> RenderedFrame:
    scene.render.filepath = str(tmp_exr)
    scene.render.use_file_extension = False
    if tmp_exr.exists():
        tmp_exr.unlink()
    _quiet_render(scene)
    if not tmp_exr.is_file():
        raise RenderError(f"Cycles wrote no image for this frame ({tmp_exr.name})")
    ch = read_exr_channels(tmp_exr)
    tmp_exr.unlink()
    prefix = render_layer(scene).name + "."
    rgb_lin = np.stack([ch[prefix + f"Combined.{c}"] for c in "RGB"], -1)
    rgb = srgb8(rgb_lin)
    z = ch[prefix + "Depth.Z"]
    valid = np.isfinite(z) & (z < BACKGROUND_DEPTH) & (z > 0)
    depth = np.where(valid, z, 0.0).astype(np.float32)
    n = np.stack([ch[prefix + f"Normal.{c}"] for c in "XYZ"], -1)
    n = np.where(valid[..., None], n, 0.0).astype(np.float32)
    idx = ch[prefix + "Object Index.X"]
    inst = np.where(valid, np.round(idx), 0).astype(np.uint16)
    return RenderedFrame(rgb, depth, n, inst, rgb_lin.astype(np.float32))


def configure_shutter(scene: bpy.types.Scene, settings: dict) -> None:
    """Cycles motion blur / rolling shutter (``synth.effects.Shutter.cycles()``)."""
    r, c = scene.render, scene.cycles
    r.use_motion_blur = settings["use_motion_blur"]
    if settings["use_motion_blur"]:
        r.motion_blur_shutter = settings["motion_blur_shutter"]
        r.motion_blur_position = settings["motion_blur_position"]
        c.rolling_shutter_duration = settings["rolling_shutter_duration"]
    c.rolling_shutter_type = settings["rolling_shutter_type"]


def render_geometry(scene: bpy.types.Scene, tmp_exr: Path, shutter: dict) -> RenderedFrame:
    """The data passes (depth, normals, ids) alone: 1 sample (its ray goes through the pixel centre),
    no denoising, with the sharp ``shutter``; the scene's own settings are restored afterwards."""
    c, r = scene.cycles, scene.render
    keep = (c.samples, c.use_denoising, c.use_adaptive_sampling, r.use_motion_blur, r.motion_blur_shutter,
            r.motion_blur_position, c.rolling_shutter_type, c.rolling_shutter_duration)
    c.samples, c.use_denoising, c.use_adaptive_sampling = 1, False, False
    configure_shutter(scene, shutter)
    try:
        return render_frame(scene, tmp_exr)
    finally:
        (c.samples, c.use_denoising, c.use_adaptive_sampling, r.use_motion_blur, r.motion_blur_shutter,
         r.motion_blur_position, c.rolling_shutter_type, c.rolling_shutter_duration) = keep
