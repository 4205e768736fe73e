"""Camera twin: offscreen MuJoCo renders that look like the rig's overhead camera.

Geometry (exact, tested against rendered features)
--------------------------------------------------
The overhead camera is orthographic, looks straight down and is centred on the dish centre;
the pixel <-> dish mapping is :mod:`ufsmm_sim.pixels` (``world_to_px``, ``px_to_world``,
re-exported here). A rendered ROI carries its ``origin_px`` so the same functions apply.

Look of the rig (FACTS: backlit dish, LED ring under the workspace)
-------------------------------------------------------------------
The MuJoCo scene is rendered with every light off and emissive materials, so each pixel is
the transmittance-weighted backlight of :mod:`ufsmm_sim.model`'s colours. The effects of
:class:`CameraEffects` are then applied in this order, each seeded and switchable: motion
blur (the robot rendered at sub-instants of the exposure from its velocity and averaged),
illumination non-uniformity (radial vignetting of the LED ring and a linear backlight ramp),
defocus (Gaussian), Bayer
mosaic + demosaic, sensor shot noise (Gaussian approximation of Poisson at ``full_well_e``)
and read noise, then quantisation to 8 bits.

Speed (issue 18; benchmarks/bench_camera.py)
--------------------------------------------
Two choices keep a full frame with the default effects inside ~16 ms on one core:

* **The backlight is not drawn.** Filling the 1280 x 1024 window with the floor plane cost
  llvmpipe more than every other geom together (6.6 of 10.8 ms). The scene is drawn instead
  in *absorbance* ``B - c`` (``B`` the floor's colour, ``c`` each geom's) on the black clear
  colour, and the frame is ``B - render``. Rendering is linear in colour (MSAA resolve,
  alpha blending and the motion-blur average are all convex combinations), so this equals
  the drawn-floor render exactly for every pixel a geom covers fully and to within one grey
  level where coverages blend. If a geom is brighter than the backlight (impossible for a
  transmittance; :mod:`ufsmm_sim.model` keeps every colour below it) the frame is drawn the
  direct way.
* **The effects run on 8-bit images** (OpenCV's fixed-point multiply and Gaussian): the noise
  is ``sigma(v) * n`` with ``sigma`` a 256-entry table of the pre-noise grey level ``v``
  (quantised to 1/64 DN or finer for the default sensor) and ``n`` a slice of a bank of
  standard normal samples stored in 1/16 steps (clipped at +-7.9). The rounding after
  vignetting and after defocus adds 2/12 DN^2 to the ~8.6 DN^2 noise variance of the
  backlight (+1 %).

Later cuts (issue 18, scenario loop), each giving the same bytes as the passes it replaced
(tested against them in ``tests/test_camera_kernels.py``): the GL rows are read into a buffer
kept per renderer and, in one compiled pass, flipped, turned into ``B - render`` and lit
(vignetting and ramp), where ``Renderer.render`` flipped through a temporary copy and three
OpenCV passes followed; the noise (sigma table, product with the bank, rounded sum) is one
look-up per pixel in a table of every (grey level, sample) pair
(:mod:`ufsmm_sim.camera_kernels`). The motion blur's sub-exposures are summed exactly in 16
bits straight from the GL rows and averaged once by look-up, where each was flipped, converted
to float and added twice (x0.63 for a 512 px window with 4 sub-exposures). Each window's
renderer has an offscreen buffer of the window's size: ``mjr_render`` clears the whole buffer,
and a 512 px window with the full sensor's buffer spent ~0.6 ms a frame clearing it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ufsmm_sim import units as U
from ufsmm_sim.backend import Frame
from ufsmm_sim.catalog import CameraConfig
from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.pixels import px_to_world, world_to_px
from ufsmm_sim.spring_drawing import spring_drawing

__all__ = ["CameraEffects", "CameraTwin", "px_to_world", "world_to_px"]

NORMAL_STEPS = 16  # the noise bank's standard normal samples are stored in 1/16 steps


@dataclass(frozen=True)
class CameraEffects:
    """Image effects of the camera twin; every one can be switched off.

    Attributes
    ----------
    motion_blur : bool
        Average ``blur_samples`` renders of the robot over the exposure (from its velocity).
    max_blur_samples : int
        Upper bound of sub-exposure renders (the count follows the blur length in px).
    vignetting : float
        Relative brightness loss at the sensor corners (0 = uniform light).
    defocus_sigma_px : float
        Gaussian defocus blur, pixels (0 = sharp). Default 1.2: the robot's silhouette edges
        of the paper's Fig. 6c rig frame are Gaussian edges of sigma 0.85 px at that frame's
        scale (1.52 sensor px per px; median of 74 near-vertical edge rows, erf fits,
        :func:`ufsmm_sim.appearance.edge_sigma_px`), and 1.2 sensor px gives the twin's
        the same 0.85 there (0.6, the default before, gave 0.52: the "crisp rectangles" of
        issue 14).
    bayer : bool
        RGGB mosaic + bilinear demosaic (colour fringes at edges, as a one-chip camera).
    full_well_e : float
        Electrons at 255 DN for shot noise (0 = no shot noise).
    read_noise_dn : float
        Gaussian read noise, DN (0 = none).
    antialias_samples : int
        Multisamples per pixel of the render (0 = one sample at the pixel centre). A sensor
        integrates light over each pixel's area; a point-sampled render aliases edges, which
        moves a 13 px fiducial's centroid by ~0.05 px with its sub-pixel position.
    backlight_ramp : float
        Linear fall-off of the backlight across the sensor, fraction of its level per 100 px
        (0 = none), brighter towards ``backlight_ramp_deg``. The rig's Fig. 6c frame has a
        plane of 1.0 grey levels per 100 of its px on its 239 backlight
        (``ufsmm_sim.appearance``); at its scale (1.53 sensor px per px, from the robot's
        width: 119 sensor px against its 78) that is 0.28 % per 100 sensor px. Its wider Fig. 6a view falls off much more
        (about 2x across the field), which the twin leaves out (the colour classes would not
        hold there).
    backlight_ramp_deg : float
        Direction of increasing backlight in the image (0 = +column, 90 = +row, i.e. down),
        degrees. Fig. 6c: brighter towards the left, slightly up (measured 170 deg).
    """

    motion_blur: bool = True
    max_blur_samples: int = 6
    vignetting: float = 0.12
    defocus_sigma_px: float = 1.2
    bayer: bool = False
    full_well_e: float = 8000.0
    read_noise_dn: float = 1.0
    antialias_samples: int = 0
    backlight_ramp: float = 0.0028
    backlight_ramp_deg: float = 170.0

    @classmethod
    def clean(cls) -> CameraEffects:
        """No effect at all: the exact render (for geometry and accuracy tests)."""
        return cls(
            motion_blur=False,
            vignetting=0.0,
            defocus_sigma_px=0.0,
            bayer=False,
            full_well_e=0.0,
            read_noise_dn=0.0,
            backlight_ramp=0.0,
        )

    def __post_init__(self) -> None:
        for name in (
            "vignetting",
            "defocus_sigma_px",
            "full_well_e",
            "read_noise_dn",
            "backlight_ramp",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CameraEffects.{name} = {v!r}: must be finite and >= 0")
        if self.vignetting >= 1:
            raise ValueError(
                "CameraEffects.vignetting must be < 1 (fraction of light lost at the corners)"
            )
        if not math.isfinite(self.backlight_ramp_deg):
            raise ValueError("CameraEffects.backlight_ramp_deg must be finite")
        # 1280 x 1024 sensor: the ramp spans at most its diagonal (1640 px) from the centre
        if self.backlight_ramp * 8.2 >= 1:
            raise ValueError(
                f"CameraEffects.backlight_ramp = {self.backlight_ramp!r} per 100 px would take "
                "the backlight to zero across the sensor: must be < 0.12"
            )
        if self.max_blur_samples < 1:
            raise ValueError("CameraEffects.max_blur_samples must be >= 1")
        if self.antialias_samples < 0:
            raise ValueError("CameraEffects.antialias_samples must be >= 0")


class CameraTwin:
    """Renders frames of a :class:`~ufsmm_sim.sim.SimBackend`'s scene.

    Parameters
    ----------
    sim : SimBackend
    seed : int
        Seeds the noise generator (frames are reproducible for a seed and state sequence).
    effects : CameraEffects, optional
    """

    def __init__(self, sim, seed: int = 0, effects: CameraEffects | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.sim = sim
        self.cam: CameraConfig = sim.rig.camera
        self.effects = effects or CameraEffects()
        self.rng = np.random.default_rng(seed)
        self._renderers: dict[tuple[int, int], object] = {}
        self._cam_id = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, "overhead")
        self._cam_pos0 = sim.model.cam_pos[self._cam_id].copy()
        self._fovy0 = float(sim.model.cam_fovy[self._cam_id])
        self._index = 0
        self._option = mujoco.MjvOption()
        # every group but the collision class's (group 3, rgba 0: invisible, yet drawn they
        # still wrote depth and punched black holes of a few pixels where they z-fought the
        # visual box they shadow)
        self._option.geomgroup[:] = 1
        self._option.geomgroup[3] = 0
        # sites are markers for the physics (magnet centre, probe tip), not things the camera
        # sees; drawn, with the lights off they came out as black 20 um dots
        self._option.sitegroup[:] = 0
        self._floor_id = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "floor_vis")
        self._init_spring()

    # ------------------------------------------------------------------------------ public
    def set_effects(self, **changes) -> None:
        """Change some effects, e.g. ``set_effects(read_noise_dn=0)``."""
        self.effects = replace(self.effects, **changes)

    def grab(self, roi: tuple[int, int, int, int] | None = None) -> Frame:
        """Render the current instant.

        Parameters
        ----------
        roi : (col0, row0, width, height), optional
            Sensor window to render (clipped to the sensor); None renders the full frame.
        """
        cam = self.cam
        if roi is None:
            c0, r0, w, h = 0, 0, cam.width_px, cam.height_px
        else:
            c0, r0, w, h = (int(v) for v in roi)
            c0, r0 = max(0, c0), max(0, r0)
            w, h = min(w, cam.width_px - c0), min(h, cam.height_px - r0)
            if w < 1 or h < 1:
                raise ValueError(
                    f"roi {roi} lies outside the {cam.width_px}x{cam.height_px} sensor"
                )
        st = self.sim.state()  # the render leaves the state as it was (motion blur restores it)
        eff = self.effects
        light = None
        if eff.vignetting > 0 or eff.backlight_ramp > 0:
            light = self._vignette(c0, r0, w, h)
        img, lit = self._render_exposure(c0, r0, w, h, st.robot_vel, light)
        img = self._effects(img, c0, r0, lit=lit)
        frame = Frame(
            rgb=img, t_s=st.t_s, index=self._index, origin_px=(c0, r0), truth=self.truth(st)
        )
        self._index += 1
        return frame

    def truth(self, st=None) -> dict:
        """Ground-truth record of the current instant (SI and pixels, full-sensor coords)."""
        st = st or self.sim.state()
        cam, g = self.cam, self.sim.robot.geometry
        p = cam.pixel_size_m
        x, y, th = st.robot_pose
        c, s = math.cos(th), math.sin(th)

        def to_world(local):
            lx, ly = local
            return np.array([x + c * lx - s * ly, y + s * lx + c * ly])

        body_fid = to_world(g.body_fiducial)
        probe_local = np.array(g.probe_fiducial) + st.deflection_m
        probe_fid = to_world(probe_local)
        parts = {ps.name: world_to_px(ps.pose[:2], cam).tolist() for ps in st.parts}
        return {
            "t_s": st.t_s,
            "robot_pose_m": [x, y, th],
            "robot_px": world_to_px([x, y], cam).tolist(),
            "theta_rad": th,
            "deflection_m": st.deflection_m.tolist(),
            "deflection_px": (st.deflection_m / p).tolist(),
            "probe_force_N": st.probe_force_N.tolist(),
            "fiducial_body_px": world_to_px(body_fid, cam).tolist(),
            "fiducial_probe_px": world_to_px(probe_fid, cam).tolist(),
            "parts_px": parts,
            "parts_pose_m": {ps.name: ps.pose.tolist() for ps in st.parts},
            "currents_A": st.currents_A.tolist(),
        }

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    # ----------------------------------------------------------------------------- rendering
    def _renderer(self, w: int, h: int):
        samples = int(self.effects.antialias_samples)
        key = (w, h, samples)
        if key not in self._renderers:
            # the offscreen buffer's multisampling and size are read from the model when the
            # context is made; set them for this renderer only. The size matters: mjr_render
            # clears the whole offscreen buffer, not the viewport, and a window's renderer
            # with the full sensor's 1280 x 1024 buffer spent ~0.6 ms a frame clearing pixels
            # it never draws (llvmpipe, 512 px window; same bytes)
            q, g = self.sim.model.vis.quality, self.sim.model.vis.global_
            saved = q.offsamples, g.offwidth, g.offheight
            q.offsamples, g.offwidth, g.offheight = samples, w, h
            try:
                self._renderers[key] = self._mj.Renderer(self.sim.model, height=h, width=w)
            finally:
                q.offsamples, g.offwidth, g.offheight = saved
        return self._renderers[key]

    def _render_exposure(
        self,
        c0: int,
        r0: int,
        w: int,
        h: int,
        robot_vel: np.ndarray | None = None,
        light: np.ndarray | None = None,
    ) -> tuple[np.ndarray, bool]:
        """Render the window, averaging sub-exposure poses of the robot for motion blur
        (``robot_vel``: the robot's ``State.robot_vel`` now, if the caller has it).

        Returns the image and whether the illumination map ``light`` (h, w, 3) is already
        applied to it: a single absorbance render applies it in the same pass as the
        read-back's flip and ``B - render`` (:func:`ufsmm_sim.camera_kernels.absorbance_lit`,
        the same bytes as the effects' multiply after it)."""
        import cv2

        sim, eff = self.sim, self.effects
        mj, m, d = self._mj, sim.model, sim.data
        cam = self.cam
        p = cam.pixel_size_m
        # window centre in the dish frame, from the pixel convention of the module docstring
        xc = (c0 + w / 2 - cam.width_px / 2) * p
        yc = (cam.height_px / 2 - r0 - h / 2) * p
        m.cam_pos[self._cam_id] = [xc * U.LENGTH, yc * U.LENGTH, self._cam_pos0[2]]
        m.cam_fovy[self._cam_id] = h * p * U.LENGTH
        rend = self._renderer(w, h)
        n = 1
        if eff.motion_blur and cam.exposure_s > 0:
            v = sim.state().robot_vel if robot_vel is None else robot_vel
            blur_px = math.hypot(v[0], v[1]) * cam.exposure_s / p
            blur_px += abs(v[2]) * cam.exposure_s * 0.6e-3 / p  # tip of the robot turning
            n = int(min(eff.max_blur_samples, max(1, math.ceil(blur_px))))
        try:
            if n == 1:
                mj.mj_camlight(m, d)
                rend.update_scene(d, camera=self._cam_id, scene_option=self._option)
                self._bend_spring(rend)
                backlight = self._absorbance_scene(rend.scene)
                if backlight is not None and light is not None:
                    return self._render_once(rend, backlight, light), True
                img = self._render_once(rend)
                if backlight is not None:
                    cv2.subtract(backlight, img, dst=img)
                return img, False
            from ufsmm_sim.camera_kernels import add_exposure, mean_exposure

            qa, va = sim._q_robot, sim._v_robot
            q0 = d.qpos.copy()
            # the sub-exposures' 8-bit renders summed exactly in 16 bits, averaged once
            # (camera_kernels.mean_exposure: the bytes of the float average truncated)
            sums = np.zeros((h, w, 3), dtype=np.uint16)
            back0 = None
            for k in range(n):
                tau = cam.exposure_s * ((k + 0.5) / n - 0.5)  # exposure centred on "now"
                for qi, vi in zip(qa, va, strict=True):
                    d.qpos[qi] = q0[qi] + d.qvel[vi] * tau
                mj.mj_kinematics(m, d)
                mj.mj_camlight(m, d)
                rend.update_scene(d, camera=self._cam_id, scene_option=self._option)
                self._bend_spring(rend)
                backlight = self._absorbance_scene(rend.scene)
                if k == 0:
                    back0 = backlight
                elif backlight != back0:  # colours do not change within an exposure
                    raise RuntimeError("the backlight changed between sub-exposures")
                rows = self._read_rows(rend)
                if rows is None:
                    rows = np.ascontiguousarray(rend.render()[::-1])  # back to GL's row order
                add_exposure(rows, sums)
            d.qpos[:] = q0
            mj.mj_kinematics(m, d)
            return mean_exposure(sums, n, back0), False
        finally:
            m.cam_pos[self._cam_id] = self._cam_pos0
            m.cam_fovy[self._cam_id] = self._fovy0

    def _render_once(self, rend, backlight=None, light: np.ndarray | None = None) -> np.ndarray:
        """``rend.render()`` (a new RGB image, top row first) with one copy less: the GL
        rows (:meth:`_read_rows`) are flipped into the new image in one pass
        (``Renderer.render`` flips in place through a temporary copy). With the
        ``backlight`` of an absorbance scene and an illumination map ``light``, that pass
        also makes ``B - render`` and lights it. Falls back to ``rend.render()`` (and
        OpenCV for the rest) if the renderer lacks the attributes this relies on."""
        import cv2

        buf = self._read_rows(rend)
        if buf is None:
            img = rend.render()
            if light is not None:
                cv2.subtract(backlight, img, dst=img)
                img = cv2.multiply(img, light, dtype=cv2.CV_8U)
            return img
        if light is not None:
            from ufsmm_sim.camera_kernels import absorbance_lit

            return absorbance_lit(buf, backlight, light)
        return cv2.flip(buf, 0)  # GL's first row is the image's bottom one

    def _read_rows(self, rend) -> np.ndarray | None:
        """Render ``rend``'s scene and read it, bottom row first, into a buffer kept per
        renderer (overwritten by the next call); None if the renderer lacks the attributes
        this relies on (then use ``rend.render()``)."""
        mj = self._mj
        ctx, rect = getattr(rend, "_mjr_context", None), getattr(rend, "_rect", None)
        gl = getattr(rend, "_gl_context", None)
        if ctx is None or rect is None or gl is None:
            return None
        bufs = self.__dict__.setdefault("_gl_rows", {})
        buf = bufs.get(id(rend))
        if buf is None or buf.shape != (rend.height, rend.width, 3):
            buf = bufs[id(rend)] = np.empty((rend.height, rend.width, 3), np.uint8)
        gl.make_current()
        mj.mjr_render(rect, rend.scene, ctx)
        mj.mjr_readPixels(buf, None, rect, ctx)
        return buf

    def _init_spring(self) -> None:
        """Look up the drawn spring's mesh (:mod:`ufsmm_sim.spring_drawing`, one mesh geom on
        the robot body) and the map from the robot frame to the mesh's compiled frame."""
        mj, m = self._mj, self.sim.model
        from ufsmm_sim.model import SPRING_MESH

        self._spring = spring_drawing(robot_shape(self.sim.robot).spring_meander)
        mesh = mj.mj_name2id(m, mj.mjtObj.mjOBJ_MESH, SPRING_MESH)
        geom = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, SPRING_MESH)
        if mesh < 0 or geom < 0:
            raise RuntimeError(f"the model lacks the drawn spring's mesh {SPRING_MESH!r}")
        adr, nv = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
        if nv != 4 * self._spring.n_pieces:
            raise RuntimeError(
                f"the drawn spring's mesh has {nv} vertices, not 4 per piece "
                f"({4 * self._spring.n_pieces}): MuJoCo merged some"
            )
        # MuJoCo moves a mesh's vertices to its centroid and principal axes and puts the
        # inverse into the geom's frame: a robot-frame point v is vertex R^T (v - p)
        rot = np.empty(9)
        mj.mju_quat2Mat(rot, m.geom_quat[geom])
        rot, pos = rot.reshape(3, 3), m.geom_pos[geom].copy()
        rest = (self._spring.vertices((0.0, 0.0)) * U.LENGTH - pos) @ rot
        err = float(np.max(np.abs(rest - m.mesh_vert[adr : adr + nv])))
        if err > 1e-4:  # MuJoCo units (mm): float32 vertices hold ~1e-7 of the ~1 mm span
            raise RuntimeError(f"the drawn spring's mesh frame is not the expected one ({err})")
        self._spring_mesh = (mesh, adr, nv, rot, pos)
        self._robot_bid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "robot")
        self._probe_bid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "probe")

    def _bend_spring(self, rend) -> None:
        """Move the drawn spring's mesh to the probe's deflection at this instant (the probe
        body's offset from the robot body, in the robot frame, so every sub-exposure of the
        motion blur gets its own) and upload it to ``rend``'s GL context."""
        mj, m, d = self._mj, self.sim.model, self.sim.data
        ctx, gl = getattr(rend, "_mjr_context", None), getattr(rend, "_gl_context", None)
        if ctx is None or gl is None:
            raise RuntimeError("cannot bend the drawn spring: the renderer has no GL context")
        rot_b = d.xmat[self._robot_bid].reshape(3, 3)
        defl = rot_b.T @ (d.xpos[self._probe_bid] - d.xpos[self._robot_bid]) / U.LENGTH
        mesh, adr, nv, rot, pos = self._spring_mesh
        m.mesh_vert[adr : adr + nv] = (self._spring.vertices(defl[:2]) * U.LENGTH - pos) @ rot
        gl.make_current()
        mj.mjr_uploadMesh(m, ctx, mesh)

    def _absorbance_scene(self, scene) -> tuple[float, float, float, float] | None:
        """Turn ``scene`` (an updated ``mjvScene``) into its absorbance drawing: the floor
        (the backlight) taken out of the view and every other geom's colour ``c`` replaced
        by ``B - c`` in 8-bit steps, ``B`` the floor's colour (module docstring, "Speed").

        Returns the backlight ``B`` in grey levels as an OpenCV scalar (the frame is then
        ``B - render``), or None, with the scene untouched, if there is no floor in the
        scene or a geom is brighter than the backlight in some channel."""
        geom_kind = self._mj.mjtObj.mjOBJ_GEOM
        floor, others = None, []
        for j in range(scene.ngeom):
            g = scene.geoms[j]
            if g.objtype == geom_kind and g.objid == self._floor_id:
                floor = g
            else:
                others.append(g)
        if floor is None:
            return None
        b8 = np.rint(floor.rgba[:3] * 255.0)
        rgba = np.array([g.rgba for g in others], dtype=np.float64).reshape(-1, 4)
        c8 = np.rint(rgba[:, :3] * 255.0)
        if np.any(c8 > b8):
            return None
        # the GL writes round(x * 255); (B8 - c8) / 255 makes it write B8 - c8 exactly
        absorb = (b8 - c8) / 255.0
        for g, a in zip(others, absorb, strict=True):
            g.rgba[:3] = a
        # zero-area and far below the camera: no fragment of the floor is drawn
        floor.size[:] = 1e-9
        floor.pos[2] -= 1e6
        return (float(b8[0]), float(b8[1]), float(b8[2]), 0.0)

    def _effects(self, img: np.ndarray, c0: int, r0: int, lit: bool = False) -> np.ndarray:
        """The effects after the render, in the module docstring's order; ``lit``: the
        illumination map is already applied (:meth:`_render_exposure`)."""
        import cv2

        eff = self.effects
        noisy = eff.full_well_e > 0 or eff.read_noise_dn > 0
        light_map = eff.vignetting > 0 or eff.backlight_ramp > 0
        if not (light_map or eff.defocus_sigma_px > 0 or eff.bayer or noisy):
            return img
        # 8-bit OpenCV ops throughout (module docstring, "Speed"); each rounds to nearest
        # and saturates to 0-255
        out = img
        h, w = out.shape[:2]
        if light_map and not lit:
            out = cv2.multiply(out, self._vignette(c0, r0, w, h), dtype=cv2.CV_8U)
        if eff.defocus_sigma_px > 0:
            # kernel radius 2 sigma, not OpenCV's 4 sigma: the dropped tail is < 0.5% of the
            # weight and the blur costs ~half
            k = 2 * math.ceil(2 * eff.defocus_sigma_px) + 1
            out = cv2.GaussianBlur(
                out, (k, k), eff.defocus_sigma_px, borderType=cv2.BORDER_REPLICATE
            )
        if eff.bayer:
            out = _bayer_roundtrip(out, c0, r0)
        if noisy:
            # shot noise (Poisson of N = DN / 255 * full well electrons, Gaussian approximation:
            # variance DN * 255 / full_well in DN^2) plus read noise, as one Gaussian draw of
            # sigma(DN) from a table of the 256 grey levels; a table of every (level,
            # sample) pair applies it in one pass (ufsmm_sim.camera_kernels: the same
            # frames as OpenCV's LUT, multiply and addWeighted)
            from ufsmm_sim.camera_kernels import apply_noise

            out = apply_noise(out, self._normal(out.size), self._noise_table())
        return out

    def _noise_table(self) -> np.ndarray:
        """:func:`ufsmm_sim.camera_kernels.noise_table` of :meth:`_sigma_table` (cached)."""
        eff = self.effects
        key = (eff.full_well_e, eff.read_noise_dn)
        cached = self.__dict__.get("_noise_tab")
        if cached is None or cached[0] != key:
            from ufsmm_sim.camera_kernels import noise_table

            lut, scale = self._sigma_table()
            cached = (key, noise_table(lut, 1.0 / (scale * NORMAL_STEPS)))
            self._noise_tab = cached
        return cached[1]

    def _sigma_table(self) -> tuple[np.ndarray, float]:
        """Noise sigma of each grey level 0-255, as uint8 in steps of ``1 / scale`` DN, and
        ``scale`` (at most 64 steps per DN, fewer when the largest sigma needs them).
        uint8 x int8 products then fit int16 (255 x 127)."""
        eff = self.effects
        key = (eff.full_well_e, eff.read_noise_dn)
        cached = self.__dict__.get("_sigma_lut")
        if cached is not None and cached[0] == key:
            return cached[1], cached[2]
        gain = 255.0 / eff.full_well_e if eff.full_well_e > 0 else 0.0
        sigma = np.sqrt(np.arange(256) * gain + eff.read_noise_dn**2)
        scale = min(64.0, 255.0 / float(sigma.max()))
        lut = np.rint(sigma * scale).astype(np.uint8)
        self._sigma_lut = (key, lut, scale)
        return lut, scale

    def _vignette(self, c0: int, r0: int, w: int, h: int) -> np.ndarray:
        """Illumination map: the radial fall-off of the LED ring's light, 1 at the sensor
        centre and ``1 - vignetting`` at the corners, times the backlight's linear ramp
        (1 at the centre), in full-sensor coordinates (so an ROI matches the same window of a
        full frame). Cached per window."""
        eff = self.effects
        key = (c0, r0, w, h, eff.vignetting, eff.backlight_ramp, eff.backlight_ramp_deg)
        cache = self.__dict__.setdefault("_vig_cache", {})
        if key not in cache:
            cam = self.cam
            cols = np.arange(c0, c0 + w, dtype=np.float32) - (cam.width_px - 1) / 2
            rows = np.arange(r0, r0 + h, dtype=np.float32) - (cam.height_px - 1) / 2
            r2 = (cols[None, :] ** 2 + rows[:, None] ** 2) / (
                (cam.width_px / 2) ** 2 + (cam.height_px / 2) ** 2
            )
            if len(cache) > 16:
                cache.clear()
            a = math.radians(eff.backlight_ramp_deg)
            ramp = 1.0 + eff.backlight_ramp / 100 * (
                math.cos(a) * cols[None, :] + math.sin(a) * rows[:, None]
            )
            vig = ((1.0 - eff.vignetting * r2) * ramp).astype(np.float32)
            cache[key] = np.repeat(vig[:, :, None], 3, axis=2)
        return cache[key]

    def _normal(self, n: int) -> np.ndarray:
        """``n`` standard normal samples times ``NORMAL_STEPS`` (int8, rounded, clipped at
        +-127, i.e. +-7.9 sigma): a slice at a random offset of a bank drawn once from the
        seeded generator. Drawing 4 M fresh samples per full frame cost ~40 ms; the bank
        (4 x a full frame) makes successive frames' noise independent in practice."""
        bank = self.__dict__.get("_bank")
        if bank is None or bank.size < 2 * n:
            size = max(4 * self.cam.width_px * self.cam.height_px * 3, 2 * n)
            normal = self.rng.standard_normal(size, dtype=np.float32)
            normal *= NORMAL_STEPS
            bank = np.clip(np.rint(normal), -127, 127).astype(np.int8)
            self._bank = bank
        start = int(self.rng.integers(0, bank.size - n))
        return bank[start : start + n]


def _bayer_roundtrip(img: np.ndarray, c0: int, r0: int) -> np.ndarray:
    """RGGB mosaic (phase from the full-sensor origin) and OpenCV bilinear demosaic of a
    uint8 image (h, w, 3)."""
    import cv2

    h, w = img.shape[:2]
    rr = (np.arange(h)[:, None] + r0) % 2
    cc = (np.arange(w)[None, :] + c0) % 2
    m8 = np.where(
        (rr == 0) & (cc == 0),
        img[..., 0],
        np.where((rr == 1) & (cc == 1), img[..., 2], img[..., 1]),
    ).astype(np.uint8)
    # OpenCV names Bayer patterns by the second row's first two pixels; shift for odd origins
    code = {
        (0, 0): cv2.COLOR_BayerBG2RGB,
        (0, 1): cv2.COLOR_BayerGB2RGB,
        (1, 0): cv2.COLOR_BayerGR2RGB,
        (1, 1): cv2.COLOR_BayerRG2RGB,
    }[(r0 % 2, c0 % 2)]
    return cv2.cvtColor(m8, code)
