"""Keeps the board texture's baked piece shadows current (services/sim/shadows.py) in a
compiled model and on its renderer: baked again, and uploaded, only when a piece has moved."""

from __future__ import annotations

import mujoco
import numpy as np

from services.common import geometry as g
from services.sim import look as sim_look
from services.sim import shadows as sim_shadows

MOVED_M = 2e-4
"""A piece that moved less than this (0.2 mm) since the last bake keeps its shadow."""
MASK_STEP = 2
"""The shadows are computed on every second texel and widened to the texture: a soft edge
loses nothing, and the bake costs a quarter."""


class ShadowBake:
    """The board texture's albedo, and the shadows last drawn on it."""

    def __init__(self, model: mujoco.MjModel, look: sim_look.SceneLook, piece_bodies: np.ndarray):
        names = [model.texture(i).name for i in range(model.ntex)]
        self._tex = names.index(sim_look.BOARD_TEXTURE_NAME)
        self._px = int(model.tex_width[self._tex])
        adr = int(model.tex_adr[self._tex])
        self._span = slice(adr, adr + self._px * self._px * 3)
        self._albedo = model.tex_data[self._span].reshape(self._px, self._px, 3).astype(np.float32)
        self._bodies = piece_bodies
        self._discs = [sim_look.piece_discs(look, n) for n in g.ALL_PIECES]
        self._lights = sim_look.shadow_lights(look)
        self._half_plate_m = look.geometry.half_plate_m
        self._baked_at: np.ndarray | None = None

    def update(self, model: mujoco.MjModel, data: mujoco.MjData, renderer: mujoco.Renderer) -> bool:
        """Bake and upload when a piece moved since the last bake; True when it did."""
        pos = data.xpos[self._bodies]
        if self._baked_at is not None and np.abs(pos - self._baked_at).max() < MOVED_M:
            return False
        self._baked_at = pos.copy()
        rot = data.xmat[self._bodies].reshape(-1, 3, 3)
        coarse = sim_shadows.shadow_factor(
            self._discs,
            pos,
            rot,
            self._lights,
            half_plate_m=self._half_plate_m,
            px=self._px // MASK_STEP,
        ).astype(np.float32)
        factor = np.repeat(np.repeat(coarse, MASK_STEP, axis=0), MASK_STEP, axis=1)
        shaded = self._albedo * factor[:, :, None]
        model.tex_data[self._span] = np.rint(shaded).astype(np.uint8).reshape(-1)
        # mujoco.Renderer keeps its GL and MuJoCo render contexts private; the texture upload
        # needs both (the context current, then mjr_uploadTexture).
        gl = renderer._gl_context
        if gl is not None:
            gl.make_current()
        mujoco.mjr_uploadTexture(model, renderer._mjr_context, self._tex)
        return True
