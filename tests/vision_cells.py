"""Cells vision has never seen, made at run time from the sim's model: any camera pose and field
of view, any image size, gray or RGB, other board and piece colours, a point lamp with shadows.

The World is built as usual, with its MJCF text edited on the way in (services.sim.model's
build_mjcf is wrapped while the World is made: the camera line gets the drawn pose and a lamp is
added); colours are set afterwards on model.mat_rgba. Vision gets only `intrinsics()`, what a
person would measure on such a rig.
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import dataclass, replace
from unittest import mock

import mujoco
import numpy as np

from schemas.messages import CameraIntrinsics
from services.common import geometry as g
from services.sim import model as sim_model
from services.sim.look import SceneLook
from services.sim.world import SimConfig, World

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class CellLook:
    """A drawn cell: camera, light, colours (None keeps the sim's own)."""

    eye_m: tuple[float, float, float] = (0.0, 0.0, 1.2)
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_deg: float = 0.0
    """Turn of the camera about its axis (the image rotated)."""
    fovy_deg: float = 24.44
    width_px: int = 250
    height_px: int = 250
    rgb: bool = False
    light_square: RGB | None = None
    dark_square: RGB | None = None
    border: RGB | None = None
    white_piece: RGB | None = None
    black_piece: RGB | None = None
    headlight: float = 1.0
    """Scale of the sim's headlight (ambient and diffuse)."""
    lamp_m: tuple[float, float, float] | None = None
    """A point lamp with shadows, or none."""
    lamp_strength: float = 0.6
    noise_std: float = 0.0
    lighting_jitter: float = 0.0
    """Per-frame relative change of the headlight and lamp (0.1: +-10 %)."""
    scene: SceneLook | None = None
    """The sim's piece set, board texture and lights (services/sim/look.py, e.g.
    STAUNTON_LOOK); None: the cell file's."""


OVERHEAD = CellLook()
OBLIQUE = CellLook(eye_m=(0.62, 0.0, 0.72), fovy_deg=45.0, width_px=640, height_px=480, rgb=True)
"""A camera 40 degrees off vertical beside the h-file, 640x480 RGB (from white's or black's
side the sim's parked arms stand between it and the board)."""


def look_at_quat(
    eye: tuple[float, float, float], target: tuple[float, float, float], roll_deg: float
) -> np.ndarray:
    """MuJoCo camera quaternion looking from eye to target (camera -z forward, +y up)."""
    e, t = np.asarray(eye, float), np.asarray(target, float)
    f = (t - e) / np.linalg.norm(t - e)
    up = np.array([0.0, 1.0, 0.0]) if abs(f[2]) > 0.99 else np.array([0.0, 0.0, 1.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    r = math.radians(roll_deg)
    x, y = math.cos(r) * x + math.sin(r) * y, -math.sin(r) * x + math.cos(r) * y
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.stack([x, y, -f], axis=1).ravel())
    return q


def _edited_mjcf(look: CellLook, original: str) -> str:
    q = look_at_quat(look.eye_m, look.target_m, look.roll_deg)
    cam = (
        f'<camera name="overhead" pos="{" ".join(f"{v:.6g}" for v in look.eye_m)}" '
        f'quat="{" ".join(f"{v:.9g}" for v in q)}" fovy="{look.fovy_deg:.9g}"/>'
    )
    text = re.sub(r'<camera name="overhead"[^>]*/>', cam, original)
    text = re.sub(
        r'<global offwidth="\d+" offheight="\d+"',
        f'<global offwidth="{max(look.width_px, 640)}" offheight="{max(look.height_px, 480)}"',
        text,
    )
    text = text.replace('shadowsize="0"', 'shadowsize="2048"')
    if look.lamp_m is not None:
        s = look.lamp_strength
        lamp = (
            f'<light name="lamp" pos="{" ".join(f"{v:.6g}" for v in look.lamp_m)}" '
            f'dir="{-look.lamp_m[0]:.6g} {-look.lamp_m[1]:.6g} {-look.lamp_m[2]:.6g}" '
            f'directional="false" castshadow="true" diffuse="{s} {s} {s}" '
            f'ambient="0 0 0" specular="0 0 0" attenuation="1 0 0" cutoff="80"/>'
        )
        text = text.replace("<worldbody>", "<worldbody>\n    " + lamp, 1)
    return text


class CellWorld:
    """A World seen through a drawn camera; `render` is what that camera shows."""

    def __init__(self, look: CellLook, seed: int = 0):
        self.look = look
        original = sim_model.build_mjcf
        with mock.patch.object(
            sim_model, "build_mjcf", lambda *a, **k: _edited_mjcf(look, original(*a, **k))
        ):
            self.world = World(SimConfig(seed=seed, look=look.scene))
        m = self.world.model
        for name, rgb in (
            ("light", look.light_square),
            ("dark", look.dark_square),
            ("border", look.border),
            ("piece_white", look.white_piece),
            ("marker_white", look.white_piece),
            ("piece_black", look.black_piece),
            ("marker_black", look.black_piece),
        ):
            if rgb is not None:
                m.mat_rgba[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, name)][:3] = rgb
        m.vis.headlight.ambient[:] *= look.headlight
        m.vis.headlight.diffuse[:] *= look.headlight
        self._rng = np.random.default_rng(seed)
        self._light0 = (
            m.vis.headlight.ambient.copy(),
            m.vis.headlight.diffuse.copy(),
            m.light_diffuse.copy(),
            m.light_ambient.copy(),
        )
        self._renderer = mujoco.Renderer(m, look.height_px, look.width_px)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = look.lamp_m is not None

    def render(self) -> np.ndarray:
        """HxW uint8 gray or HxWx3 RGB, noise and light change added when the look has them."""
        if self.look.lighting_jitter > 0:
            k = 1.0 + float(
                self._rng.uniform(-self.look.lighting_jitter, self.look.lighting_jitter)
            )
            m = self.world.model
            m.vis.headlight.ambient[:] = self._light0[0] * k
            m.vis.headlight.diffuse[:] = self._light0[1] * k
            m.light_diffuse[:] = self._light0[2] * k
            m.light_ambient[:] = self._light0[3] * k  # every light alike, as World.render
        bake = self.world._bake  # the Staunton look's shadows, drawn into the board texture
        if bake is not None:
            bake.update(self.world.model, self.world.data, self._renderer)
        self._renderer.update_scene(self.world.data, "overhead")
        rgb = self._renderer.render().astype(np.float32)
        img = (
            rgb
            if self.look.rgb
            else (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2])
        )
        if self.look.noise_std > 0:
            img = img + self._rng.normal(0.0, self.look.noise_std, img.shape)
        out: np.ndarray = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return out

    def intrinsics(self) -> CameraIntrinsics:
        """What vision is told: resolution, field of view, square size."""
        return CameraIntrinsics(
            width_px=self.look.width_px,
            height_px=self.look.height_px,
            fovy_deg=self.look.fovy_deg,
            square_m=g.SQUARE_M,
        )

    def close(self) -> None:
        """Free the renderer and the World's."""
        self._renderer.close()
        self.world.close()


def _rgb(rng: random.Random, lo: float, hi: float, tint: float = 0.15) -> RGB:
    v = rng.uniform(lo, hi)
    return tuple(min(1.0, max(0.0, v * (1 + rng.uniform(-tint, tint)))) for _ in range(3))  # type: ignore[return-value]


def random_look(rng: random.Random, base: CellLook) -> CellLook:
    """A cell drawn about `base`'s camera: +-10 deg and +-5 cm, any image rotation (the overhead
    camera's field of view widened so that the turned board stays in view), other board and
    piece colours (dark frames among them), the headlight dimmed or a single low lamp."""
    ex, ey, ez = base.eye_m
    d = math.radians(10.0)
    # Turn the eye about the target by up to 10 degrees, then move it up to 5 cm.
    yaw, tilt = rng.uniform(-d, d), rng.uniform(-d, d)
    r = math.hypot(ex, ey)
    ang = math.atan2(ey, ex) + yaw if r > 1e-6 else 0.0
    dist = math.sqrt(ex * ex + ey * ey + ez * ez)
    elev = math.atan2(ez, r) + tilt
    eye = (
        dist * math.cos(elev) * math.cos(ang) + rng.uniform(-0.05, 0.05),
        dist * math.cos(elev) * math.sin(ang) + rng.uniform(-0.05, 0.05),
        dist * math.sin(elev) + rng.uniform(-0.05, 0.05),
    )
    if r < 1e-6:  # overhead: tilt it instead of orbiting
        eye = (
            dist * math.sin(tilt) + rng.uniform(-0.05, 0.05),
            dist * math.sin(yaw) + rng.uniform(-0.05, 0.05),
            ez + rng.uniform(-0.05, 0.05),
        )
    target = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0)
    # A set must stand out from its board: white pieces at least 1.15 times as bright as the
    # light squares, black ones at most 0.6 times the dark squares (drawn below).
    light_sq = _rgb(rng, 0.5, 0.8)
    dark_sq = _rgb(rng, 0.15, 0.45)
    dark_frame = rng.random() < 0.5
    border = _rgb(rng, 0.03, 0.12) if dark_frame else _rgb(rng, 0.2, 0.6)
    lamp = None
    headlight = rng.uniform(0.6, 1.1)
    if rng.random() < 0.4:  # a single low lamp beside the board
        a = rng.uniform(0, 2 * math.pi)
        lamp = (0.6 * math.cos(a), 0.6 * math.sin(a), rng.uniform(0.35, 0.7))
        headlight = rng.uniform(0.35, 0.6)
    roll = rng.uniform(0, 360)
    # The sim's overhead camera sees the board edge to edge: turned, its corners would leave
    # the image, so a turned camera gets a lens that sees the diagonal.
    fovy = base.fovy_deg * (1.5 if r < 1e-6 else 1.0)
    return replace(
        base,
        eye_m=eye,
        target_m=target,
        roll_deg=roll,
        fovy_deg=fovy,
        light_square=light_sq,
        dark_square=dark_sq,
        border=border,
        white_piece=_rgb(rng, min(1.0, 1.15 * max(light_sq)), 1.0, 0.02),
        black_piece=_rgb(rng, 0.02, 0.6 * min(dark_sq)),
        headlight=headlight,
        lamp_m=lamp,
        lamp_strength=rng.uniform(0.4, 0.8),
        noise_std=rng.uniform(0.0, 3.0),
        lighting_jitter=0.1,
    )
