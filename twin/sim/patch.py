"""Soft tactile patch model: two domed 20 x 20 Tac3D pads against a primitive object (numpy; the
same step compiled is in :mod:`twin.sim.patch_kernel`).

Per sensing point i (reference surface point p_i, outward unit normal n_i of the domed elastomer):

* indentation d_i = -sdf_object(p_i) (the depth of the undeformed surface point inside the object);
* normal force f_n,i = max(0, k_n d_i + c_n d'_i) along n_i, no adhesion, with the object's surface
  compliance in series: 1/k_n = 1/k_n,pad + c_obj (per-point stiffnesses);
* tangential elastic spring to an anchor fixed on the object surface (object frame) while the point
  sticks: f_t,i = -k_t u_t,i - c_t v_t,i, u_t the tangential part of (anchor - p_i); when
  |f_t,i| would exceed mu f_n,i the anchor slides so that |k_t u_t,i| = mu f_n,i (the point slips).

The object's response to the patch is integrated *linearly implicitly* (backward Euler on the
6-DOF object with the patch's stiffness and damping matrices), so that stiff pads and light
objects stay stable at the physics rate (docs/physics.md): the per-point forces returned are the
linearised end-of-step forces, and their sum is the wrench to apply to the object for the step.
Their opposite acts on the pads. Everything is in SI units (m, N, s) and world coordinates;
:meth:`PatchModel.sensor_arrays` converts to the Tac3D frame conventions (mm, N, z out of the
elastomer, pressing gives negative z forces).

One module for the patch model: its linearly implicit step couples every point of both pads with the
object, so the per-point forces, the stick/slip state and the step are one piece.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.errors import TwinConfigError, brief
from twin.rig_geometry import R_TOOL_PAD
from twin.sim import patch_kernel as _kernel
from twin.sim.patch_kernel import SHAPE_CODES as _SHAPE_CODES

__all__ = [
    "ObjectGeometry",
    "PadParams",
    "PatchModel",
    "PatchStep",
    "pad_reference",
]

F64 = NDArray[np.float64]
#: points farther than this outside the object are skipped until the object moves (m)
CANDIDATE_MARGIN_M = 0.6e-3
#: a point slips when its spring force exceeds the friction cap by more than this (N): a point
#: pressed with no force (f_n clipped to 0) has a cap of 0 and, just touched, a spring of rounding
#: size (1e-19 m), and which side of 0 that rounding falls on must not decide its state
SLIP_TIE_N = 1e-12
#: the relative speed and rate of the object in the grip below which a linearised step may stand in for
#: a full one (PatchModel.step_linear)
LINEAR_MAX_REL_SPEED_M_S = 5e-3
LINEAR_MAX_REL_RATE_RAD_S = 0.1
#: the per-point step's implementations: compiled (twin.sim.patch_kernel) and this module's numpy
#: code, the reference the compiled one is tested against
KERNELS = ("numba", "numpy")


@dataclass(frozen=True, slots=True)
class PadParams:
    """Tac3D-like pad. Lengths in mm (sensor frame), stiffness per sensing point.

    Attributes:
        rows, cols: grid (20 x 20 for AD2/A1/HDL1).
        pitch_mm: point spacing (AD2: about 1.0 mm).
        dome_radius_mm: radius of the spherical-cap elastomer surface.
        apex_height_mm: z of the dome apex in the sensor frame (Tac3D: z about 7-11 mm).
        normal_stiffness_n_per_mm: pad normal stiffness per point (1 mm^2).
        shear_stiffness_n_per_mm: pad tangential stiffness per point.
        normal_damping_s, shear_damping_s: damping time constants, c = k * tau.
    """

    rows: int = 20
    cols: int = 20
    pitch_mm: float = 1.0
    dome_radius_mm: float = 40.0
    apex_height_mm: float = 11.0
    normal_stiffness_n_per_mm: float = 0.2
    shear_stiffness_n_per_mm: float = 0.1
    normal_damping_s: float = 0.002
    shear_damping_s: float = 0.002

    def __post_init__(self) -> None:
        for key in (
            "pitch_mm",
            "dome_radius_mm",
            "apex_height_mm",
            "normal_stiffness_n_per_mm",
            "shear_stiffness_n_per_mm",
        ):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise TwinConfigError(f"pad.{key} must be a positive number, got {brief(v)}")
        for key in ("normal_damping_s", "shear_damping_s"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                raise TwinConfigError(f"pad.{key} must be >= 0, got {brief(v)}")
        if self.rows < 2 or self.cols < 2:
            raise TwinConfigError(f"pad grid must be at least 2 x 2, got {self.rows} x {self.cols}")
        half_diag = 0.5 * self.pitch_mm * np.hypot(self.rows - 1, self.cols - 1)
        if half_diag >= self.dome_radius_mm:
            raise TwinConfigError(
                f"pad.dome_radius_mm ({self.dome_radius_mm}) must exceed the grid half-diagonal "
                f"({half_diag:.1f} mm)"
            )

    @property
    def n_points(self) -> int:
        return self.rows * self.cols


_COMPILED = False


def compile_kernel() -> None:
    """Compile the numba kernel's functions the twin runs (or load them from numba's disk cache) by
    running each once on a sphere squeezed between the pads, so that a twin's first steps do not pay
    for it (compiling takes seconds on a machine's first run, loading about half a second). Once per
    process. The noise-free ``sensor_arrays`` and ``resultants`` alone, which only tests call, load
    when first called."""
    global _COMPILED
    if _COMPILED:
        return
    pad = PadParams()
    pm = PatchModel(pad, ObjectGeometry("sphere", {"radius_m": 0.0302}), kernel="numba")
    pm.set_pad_layout(R_TOOL_PAD, pad.apex_height_mm * 1e-3)
    z3, i3 = np.zeros(3), np.eye(3)
    state: dict[str, Any] = dict(grip_rot=i3, grip_pos=z3, grip_lin_vel=z3, grip_ang_vel=z3, obj_pos=z3,
                                 obj_rot=i3, obj_lin_vel=z3, obj_ang_vel=z3, dt_s=1 / 240)  # fmt: skip
    for implicit in (False, True):
        pm.step_gripper(**state, half_width_m=0.03, finger_speed_m_s=0.0, mu=0.5, mass_kg=0.02,
                        inertia_diag=np.full(3, 7e-6), external_wrench=np.zeros(6),
                        implicit=implicit)  # fmt: skip
    pm.step_linear(**state, external_wrench=np.zeros(6))
    pm.stick_fraction()
    pm.measured_arrays(np.zeros(4 * pm.n_per_pad * 3), 1e-3, 1e-3)  # and measured_frames
    _COMPILED = True


def pad_reference(params: PadParams) -> tuple[F64, F64]:
    """Undeformed surface points (N x 3, mm) and outward unit normals (N x 3) in the sensor frame.

    Row-major grid centred on the sensor z axis; the surface is a spherical cap of radius
    ``dome_radius_mm`` whose apex is at z = ``apex_height_mm``.
    """
    xs = (np.arange(params.cols) - (params.cols - 1) / 2.0) * params.pitch_mm
    ys = (np.arange(params.rows) - (params.rows - 1) / 2.0) * params.pitch_mm
    yy, xx = np.meshgrid(ys, xs, indexing="ij")  # row-major: rows along y, columns along x
    R = params.dome_radius_mm
    centre_z = params.apex_height_mm - R
    zz = centre_z + np.sqrt(R * R - xx**2 - yy**2)
    pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)
    normals = pts - np.array([0.0, 0.0, centre_z])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return pts, normals


class ObjectGeometry:
    """Signed distance (m) of points given in the object frame to a primitive (negative inside)."""

    def __init__(self, shape: str, size: dict[str, Any]) -> None:
        self.shape = shape
        if shape == "sphere":
            self._r = float(size["radius_m"])
            params = [self._r, 0.0, 0.0]
        elif shape == "cylinder":  # axis = object z
            self._r = float(size["radius_m"])
            self._h = float(size["height_m"]) / 2.0
            params = [self._r, self._h, 0.0]
        elif shape == "box":
            self._b = np.asarray(size["half_extents_m"], dtype=np.float64)
            params = list(self._b)
        elif shape == "ellipsoid":
            self._e = np.asarray(size["semi_axes_m"], dtype=np.float64)
            params = list(self._e)
        else:
            raise TwinConfigError(
                f"object shape must be one of sphere, cylinder, box, ellipsoid; got {brief(shape)}"
            )
        #: the shape's three numbers as the compiled kernel reads them (twin.sim.patch_kernel): the
        #: radius; the radius and half height; the half extents; the semi-axes
        self.params = np.array(params, dtype=np.float64)

    def sdf(self, q: F64) -> F64:
        """Signed distance, exact inside (where the indentation is read) and a lower bound outside."""
        s = self.shape
        if s == "sphere":
            return np.sqrt(np.einsum("ij,ij->i", q, q)) - self._r
        if s == "cylinder":
            # the radial distance as sqrt(x^2 + y^2), not hypot: the same values to rounding at a fraction
            # of the cost (no point comes near hypot's overflow range), and what the kernel computes
            dr = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) - self._r
            return np.maximum(dr, np.abs(q[:, 2]) - self._h)
        if s == "box":
            return (np.abs(q) - self._b).max(axis=1)
        # ellipsoid: first-order distance, exact on the surface and accurate for shallow depths
        qe = q / self._e
        k0 = np.sqrt(np.einsum("ij,ij->i", qe, qe))
        qe /= self._e
        k1 = np.sqrt(np.einsum("ij,ij->i", qe, qe))
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    def outward_normal(self, q: F64) -> F64:
        """Outward unit surface normals (object frame) for points near or inside the surface."""
        s = self.shape
        if s == "sphere":
            return _unit_rows(q)
        if s == "cylinder":
            rho = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1])
            side = (rho - self._r) >= (np.abs(q[:, 2]) - self._h)
            n = q * (1.0 / np.maximum(rho, 1e-12))[:, None]
            if side.all():  # the usual grasp: on the mantle
                n[:, 2] = 0.0
                return n
            n[:, 0] = np.where(side, n[:, 0], 0.0)
            n[:, 1] = np.where(side, n[:, 1], 0.0)
            n[:, 2] = np.where(side, 0.0, np.sign(q[:, 2]))
            return n
        if s == "box":
            d = np.abs(q) - self._b
            k = d.argmax(axis=1)
            n = np.zeros_like(q)
            n[np.arange(len(q)), k] = np.sign(q[np.arange(len(q)), k])
            return n
        return _unit_rows(q / self._e**2)


def _unit_rows(v: F64) -> F64:
    return v / np.maximum(np.sqrt(np.einsum("ij,ij->i", v, v)), 1e-12)[:, None]


class PatchStep:
    """Result of one patch step, in the gripper frame G (SI) except where noted.

    Attributes:
        idx: indices (into the 2 x N stacked points, pad 0 first) of the points in contact.
        stick: per contact point, True while it sticks.
        wrench_on_object: [F (N), torque about the object's centre of mass (N m)], world frame.
        pad_force_n: total force on each pad (2 x 3, world) = minus the object's, split by pad.
        normals: per contact point unit normal of the (conformed) elastomer surface, G frame.
        force_on_object_n: per contact point force on the object (len(idx) x 3, G), the linearised
            end-of-step force whose sum is the applied wrench (computed on first access; normal
            parts clipped at 0 and tangential parts capped at mu f_n, which the sum does not see).
    """

    __slots__ = ("_f", "_lazy", "idx", "normals", "pad_force_n", "stick", "wrench_on_object")

    def __init__(
        self,
        idx: NDArray[np.intp],
        stick: NDArray[np.bool_],
        wrench: F64,
        pad_force: F64,
        f: F64 | None = None,
        lazy: Any = None,
        normals: F64 | None = None,
    ) -> None:
        self.idx = idx
        self.normals = normals if normals is not None else np.zeros((len(idx), 3))
        self.stick = stick
        self.wrench_on_object = wrench
        self.pad_force_n = pad_force
        self._f = f
        self._lazy = lazy

    @property
    def force_on_object_n(self) -> F64:
        if self._f is None:
            self._f = self._lazy()
            self._lazy = None
        return self._f


def measured_sums(force: F64, normals: F64, sigma: float) -> F64:
    """(sum |f_t,i|, sum |f_n,i|) of measured point forces, |f_t,i| de-biased in the square for
    2-D Gaussian noise of ``sigma`` per component (E|v + n|^2 = |v|^2 + 2 sigma^2)."""
    fn = np.einsum("ij,ij->i", force, normals)
    ft = force - fn[:, None] * normals
    ft2 = np.maximum(np.einsum("ij,ij->i", ft, ft) - 2.0 * sigma * sigma, 0.0)
    return np.array([float(np.sqrt(ft2).sum()), float(np.abs(fn).sum())])


_I3 = np.eye(3)


def _skew(w: F64) -> F64:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _sum_cross(r: F64, f: F64) -> F64:
    """sum_i r_i x f_i, via one 3 x 3 product (np.cross is slow on small arrays)."""
    M = r.T @ f
    return np.array([M[1, 2] - M[2, 1], M[2, 0] - M[0, 2], M[0, 1] - M[1, 0]])


def _cross3(a: F64, b: F64) -> F64:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _cross_rows(a: F64, b: F64) -> F64:
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


class PatchModel:
    """Two pads (index 0 = left, 1 = right) against one object; holds the per-point stick anchors."""

    def __init__(
        self,
        pad: PadParams,
        geometry: ObjectGeometry,
        *,
        object_compliance_mm_per_n: float = 0.0,
        kernel: str = "numba",
    ) -> None:
        if kernel not in KERNELS:
            raise TwinConfigError(f"tactile kernel must be one of {', '.join(KERNELS)}; got {brief(kernel)}")
        self.kernel = kernel
        self.pad = pad
        self.geometry = geometry
        ref_mm, nrm = pad_reference(pad)
        self.n_per_pad = pad.n_points
        self.ref_mm = ref_mm
        self.ref_normals = nrm
        self._ref_m = ref_mm * 1e-3
        # stiffnesses per point, SI
        kn_pad = pad.normal_stiffness_n_per_mm * 1e3
        kt_pad = pad.shear_stiffness_n_per_mm * 1e3
        self.kn_pad = kn_pad
        self.kt_pad = kt_pad
        self.set_object_compliance(object_compliance_mm_per_n)
        n2 = 2 * self.n_per_pad
        self.anchors_obj = np.zeros((n2, 3))
        self.in_contact = np.zeros(n2, dtype=bool)
        self.last: PatchStep | None = None
        self._truth: tuple[PatchStep, NDArray[np.float64]] | None = None  # _pad_truth's, per step
        self._istate = np.zeros(7, dtype=np.int64)  # the compiled kernel's integer state
        self.last_P = np.zeros((n2, 3))

    def set_object_compliance(self, compliance_mm_per_n: float) -> None:
        """Series compliance of the object surface per point (mm/N; 0 = rigid)."""
        if not (np.isfinite(compliance_mm_per_n) and compliance_mm_per_n >= 0):
            raise TwinConfigError(f"compliance_mm_per_n must be >= 0, got {brief(compliance_mm_per_n)}")
        c_obj = compliance_mm_per_n * 1e-3  # m/N
        self.kn = 1.0 / (1.0 / self.kn_pad + c_obj)
        self.kt = 1.0 / (1.0 / self.kt_pad + c_obj)
        self.cn = self.kn * self.pad.normal_damping_s
        self.ct = self.kt * self.pad.shear_damping_s
        self._proportional = self.pad.normal_damping_s == self.pad.shear_damping_s
        if hasattr(self, "kernel_args"):  # the layout is set: the compiled step reads the new values
            self._pack_kernel_args()

    def reset(self) -> None:
        self.anchors_obj[:] = 0.0
        self.in_contact[:] = False
        self.last = None
        self._cand_ref: tuple[F64, F64, float] | None = None
        self._H: F64 | None = None
        self.linear_ok = False
        self._istate[:] = 0

    # -- one step ---------------------------------------------------------------------------------
    def set_pad_layout(self, pad_rot_g: F64, apex_offset_m: float) -> None:
        """Fix the sensor frames in the gripper frame G (fingers close along G's y axis).

        pad_rot_g: 2 x 3 x 3 sensor-to-gripper rotations; sensor k's origin is at
        y = +-(half_width + apex_offset_m) (pad 0 at +y). Needed before :meth:`step_gripper`.
        """
        self._pad_rot_g = np.asarray(pad_rot_g, dtype=np.float64)
        sign = np.repeat([1.0, -1.0], self.n_per_pad)
        base = np.concatenate([self._ref_m @ self._pad_rot_g[k].T for k in range(2)])
        base[:, 1] += sign * apex_offset_m
        self._base_g = base
        self._sign = sign
        self._P_g = base.copy()
        self._half_width = 0.0
        self._H = None
        self._H_key = (0, 0)
        self._H_age = 0
        self._A_inv = np.eye(6)
        self._cand: NDArray[np.intp] = np.arange(2 * self.n_per_pad)
        self._cand_ref = None
        self._cand_age = 0
        #: the last full step left a linearisation that the next step may use (:meth:`step_linear`)
        self.linear_ok = False
        self._lin: tuple[F64, F64, F64, F64, F64] | None = None
        self._last_dV = np.zeros(6)
        self._ones = np.ones(2 * self.n_per_pad)
        self._r_aug = np.ones((2 * self.n_per_pad, 4))
        self._N_g = np.concatenate([self.ref_normals @ self._pad_rot_g[k].T for k in range(2)])
        self._N_cand = self._N_g.copy()
        self._sensor_normals: F64 | None = None
        # the compiled kernel's state (twin.sim.patch_kernel): candidate reference and placement,
        # candidates, H and its inverse, the last full step's linearisation
        n2 = 2 * self.n_per_pad
        self._fstate = np.zeros(14)
        self._istate[:] = 0
        self._cand_buf = np.empty(n2, dtype=np.intp)
        self._N_buf = np.empty((n2, 3))
        self._H_buf = np.zeros((6, 6))
        self._A_inv_buf = np.eye(6)
        self._lin_buf = np.zeros(15)
        self._zero6 = np.zeros(6)
        self._shape_code = _SHAPE_CODES[self.geometry.shape]
        self._pack_kernel_args()

    def _pack_kernel_args(self) -> None:
        #: the compiled full step's arguments after the step's own (patch_kernel.full_step): the
        #: layout, the parameters and the state arrays, which the kernel updates in place
        self.kernel_args = (
            self._base_g, self._sign, self._N_g, self.n_per_pad, self._shape_code, self.geometry.params,
            CANDIDATE_MARGIN_M, SLIP_TIE_N, self.kn, self.cn, self.kt, self.ct, self.pad.normal_damping_s,
            self._proportional, self._P_g, self._fstate, self._istate, self._cand_buf, self._N_buf,
            self.in_contact, self.anchors_obj, self._H_buf, self._A_inv_buf, self._last_dV, self._lin_buf,
        )  # fmt: skip

    def step_gripper(
        self,
        *,
        grip_rot: F64,
        grip_pos: F64,
        grip_lin_vel: F64,
        grip_ang_vel: F64,
        half_width_m: float,
        finger_speed_m_s: float,
        obj_pos: F64,
        obj_rot: F64,
        obj_lin_vel: F64,
        obj_ang_vel: F64,
        mu: float,
        dt_s: float,
        mass_kg: float,
        inertia_diag: F64,
        external_wrench: F64 | None = None,
        implicit: bool = True,
    ) -> PatchStep:
        """Advance the anchors to the current poses and return the forces for the next ``dt_s``.

        Computed in the gripper frame G (TCP pose ``grip_rot``, ``grip_pos``; twist at the TCP), where
        the pad points only move along y with the fingers. Results (:class:`PatchStep`) are in G;
        ``wrench_on_object`` and ``pad_force_n`` are rotated back to the world.

        Args:
            half_width_m: half the opening (pad apex to the TCP plane).
            finger_speed_m_s: rate of change of the half opening (> 0 opening).
            obj_pos, obj_rot, obj_lin_vel, obj_ang_vel: object centre of mass state (world).
            mu: friction coefficient now; dt_s: the step the forces act over.
            mass_kg, inertia_diag: object inertia (body frame diagonal) for the implicit solve.
            external_wrench: other forces on the object over the step (world; gravity, table), used
                by the implicit solve so that its equilibrium is exact.
            implicit: False = explicit forces at the current state (quasi-static use).
        """
        if self.kernel == "numba":
            return self._step_compiled(
                grip_rot, grip_pos, grip_lin_vel, grip_ang_vel, half_width_m, finger_speed_m_s,
                obj_pos, obj_rot, obj_lin_vel, obj_ang_vel, mu, dt_s, mass_kg, inertia_diag,
                external_wrench, implicit,
            )  # fmt: skip
        Rg = grip_rot
        P = self._P_g
        if half_width_m != self._half_width:
            P[:, 1] = self._base_g[:, 1] + self._sign * half_width_m
            self._half_width = half_width_m
        x = (obj_pos - grip_pos) @ Rg
        Ro = Rg.T @ obj_rot
        # candidate points: those within CANDIDATE_MARGIN_M of the object at the last full evaluation;
        # the full 2 x N set is re-evaluated when the object has moved enough relative to the pads
        ref = self._cand_ref
        dxr = x - ref[0] if ref is not None else x
        if (
            ref is None
            or self._cand_age >= 24
            or abs(half_width_m - ref[2]) > 1.5e-4
            or float(dxr @ dxr) > 2.25e-8  # 0.15 mm
            or 3.0 - float(np.vdot(Ro, ref[1])) > 1e-5  # trace(Ro^T Ro_ref) = 1 + 2 cos(angle): 3 mrad
        ):
            q_all = (P - x) @ Ro
            d_all = self.geometry.sdf(q_all)
            cand = np.flatnonzero(d_all < CANDIDATE_MARGIN_M)
            self._cand = cand
            self._cand_ref = (x, Ro, half_width_m)
            self._cand_age = 0
            q = np.take(q_all, cand, axis=0)
            depth_c = -np.take(d_all, cand)
            # the elastomer conforms to the object where it touches: its normal there is minus the
            # object's outward normal (the dome's where the two differ by more than 60 degrees). Kept
            # with the candidates: it turns by < 0.3 degrees before they are re-evaluated.
            Nd = np.take(self._N_g, cand, axis=0)
            Nk = -(self.geometry.outward_normal(q) @ Ro.T)
            bad = np.einsum("ij,ij->i", Nk, Nd) < 0.5
            if bad.any():
                Nk[bad] = Nd[bad]
            self._N_cand = Nk
            if len(cand) < len(P):
                outside = np.ones(len(P), dtype=bool)
                outside[cand] = False
                self.in_contact[outside] = False
        else:
            cand = self._cand
            self._cand_age += 1
            q = (np.take(P, cand, axis=0) - x) @ Ro
            depth_c = -self.geometry.sdf(q)
        contact_c = depth_c > 0.0
        was = self.in_contact[cand]
        new = contact_c & ~was
        if new.any():
            self.anchors_obj[cand[new]] = q[new]
        self.in_contact[cand] = contact_c
        idx = cand[contact_c]
        if len(idx) == 0:
            step = PatchStep(idx, np.zeros(0, dtype=bool), np.zeros(6), np.zeros((2, 3)), f=np.zeros((0, 3)))
            self.last = step
            return step
        depth = depth_c[contact_c]
        Pc = np.take(P, idx, axis=0)
        Nc = self._N_cand[contact_c]
        dc = depth
        k1 = int(np.searchsorted(idx, self.n_per_pad))  # idx is sorted: pad 0's points come first
        r = Pc - x
        w_o = obj_ang_vel @ Rg
        w_g = grip_ang_vel @ Rg
        c0 = (obj_lin_vel - grip_lin_vel) @ Rg - _cross3(w_o, x)
        dw = w_o - w_g
        vn = None
        if np.abs(dw).max() > 1e-4:  # below, the rotation term is < 1e-5 m/s on a 0.1 m object
            vrel = Pc @ _skew(dw).T + c0
        else:
            vrel = np.empty_like(Pc)
            vrel[:] = c0
            if finger_speed_m_s == 0.0:
                vn = Nc @ c0
        if finger_speed_m_s != 0.0:
            vrel[:k1, 1] -= finger_speed_m_s
            vrel[k1:, 1] += finger_speed_m_s
        if vn is None:
            vn = np.einsum("ij,ij->i", vrel, Nc)
        fn = self.kn * dc - self.cn * vn
        np.maximum(fn, 0.0, out=fn)
        # tangential spring to the anchor. The grasp-axis (G y) part of the relative displacement
        # is the squeeze itself: an incompressible elastomer pressed onto a much stiffer object
        # carries no shear from normal loading (Dundurs beta = 0), so it does not stretch the
        # springs; without this the dome's tilt turns the squeeze into a radial shear field with
        # |f_t| / |f_n| of about 0.1 and no load at all.
        anchors = np.take(self.anchors_obj, idx, axis=0)
        u = anchors @ Ro.T + (x - Pc)
        u[:, 1] = 0.0
        un = np.einsum("ij,ij->i", u, Nc)
        ut = u - un[:, None] * Nc
        ft = ut * (-self.kt)
        fe_mag = np.sqrt(np.einsum("ij,ij->i", ft, ft))
        cap = mu * fn
        slip = fe_mag > cap + SLIP_TIE_N
        stick = ~slip
        if slip.any():
            # the anchors of slipping points slide back so that |k_t u_t| = mu f_n
            scale = np.minimum(cap / np.maximum(fe_mag, 1e-300), 1.0)
            ft *= scale[:, None]
            a_new = anchors + (ut * (scale - 1.0)[:, None]) @ Ro
            self.anchors_obj[idx] = a_new
        if self.ct > 0.0:
            # shear damping of the sticking points (not capped: it is small next to the spring);
            # like the springs, it ignores the squeeze's own motion along the grasp axis
            cs = self.ct * stick
            v_sh = vrel.copy()
            v_sh[:, 1] = 0.0
            vn_sh = np.einsum("ij,ij->i", v_sh, Nc)
            ft -= cs[:, None] * v_sh
            ft += (cs * vn_sh)[:, None] * Nc
        f = fn[:, None] * Nc + ft
        if implicit:
            inertia = (Ro * inertia_diag) @ Ro.T
            ext = None if external_wrench is None else (external_wrench.reshape(2, 3) @ Rg).ravel()
            rel_twist = np.empty(6)
            rel_twist[:3] = c0 + _cross3(w_o - w_g, x)
            rel_twist[3:] = w_o - w_g
            W, F1, lazy = self._implicit(
                f, fn, ft, r, Nc, vrel, vn, stick, k1, mu, dt_s, mass_kg, inertia, ext, rel_twist
            )
            f_now = None
            dV = self._last_dV
            self._lin = (
                Rg @ W[:3],
                Rg @ W[3:],
                Rg @ F1,
                obj_lin_vel + Rg @ dV[:3],
                obj_ang_vel + Rg @ dV[3:],
            )
            self.linear_ok = self._proportional
        else:
            W = np.concatenate([f.sum(axis=0), _sum_cross(r, f)])
            F1 = f[k1:].sum(axis=0)
            f_now, lazy = f, None
        F_w = Rg @ W[:3]
        F1_w = Rg @ F1
        wrench = np.empty(6)
        wrench[:3] = F_w
        wrench[3:] = Rg @ W[3:]
        pad_force = np.empty((2, 3))
        pad_force[0] = F1_w - F_w
        pad_force[1] = -F1_w
        step = PatchStep(idx, stick, wrench, pad_force, f=f_now, lazy=lazy, normals=Nc)
        self.last = step
        return step

    def advance(
        self, grip_rot: F64, grip_pos: F64, grip_lin_vel: F64, grip_ang_vel: F64, half_width_m: float,
        finger_speed_m_s: float, obj_pos: F64, obj_rot: F64, obj_lin_vel: F64, obj_ang_vel: F64, mu: float,
        dt_s: float, mass_kg: float, inertia_diag: F64, external_wrench: F64, implicit: bool, linear: bool,
    ) -> PatchStep:  # fmt: skip
        """One physics step of the patch: :meth:`step_linear` when ``linear`` allows it and it is valid,
        else :meth:`step_gripper` (the arguments are theirs, positional: the twin calls this on every
        step)."""
        if self.kernel == "numba":
            if linear:
                res = self._linear_compiled(
                    grip_rot, grip_pos, grip_lin_vel, grip_ang_vel, obj_pos, obj_lin_vel, obj_ang_vel, dt_s,
                    external_wrench, LINEAR_MAX_REL_SPEED_M_S, LINEAR_MAX_REL_RATE_RAD_S,
                )  # fmt: skip
                if res is not None:
                    return res
            return self._step_compiled(
                grip_rot, grip_pos, grip_lin_vel, grip_ang_vel, half_width_m, finger_speed_m_s, obj_pos,
                obj_rot, obj_lin_vel, obj_ang_vel, mu, dt_s, mass_kg, inertia_diag, external_wrench, implicit,
            )  # fmt: skip
        if linear:
            lin = self.step_linear(
                grip_rot=grip_rot, grip_pos=grip_pos, grip_lin_vel=grip_lin_vel, grip_ang_vel=grip_ang_vel,
                obj_pos=obj_pos, obj_rot=obj_rot, obj_lin_vel=obj_lin_vel, obj_ang_vel=obj_ang_vel, dt_s=dt_s,
                external_wrench=external_wrench,
            )  # fmt: skip
            if lin is not None:
                return lin
        return self.step_gripper(
            grip_rot=grip_rot, grip_pos=grip_pos, grip_lin_vel=grip_lin_vel, grip_ang_vel=grip_ang_vel,
            half_width_m=half_width_m, finger_speed_m_s=finger_speed_m_s, obj_pos=obj_pos, obj_rot=obj_rot,
            obj_lin_vel=obj_lin_vel, obj_ang_vel=obj_ang_vel, mu=mu, dt_s=dt_s, mass_kg=mass_kg,
            inertia_diag=inertia_diag, external_wrench=external_wrench, implicit=implicit,
        )  # fmt: skip

    def step_linear(
        self,
        *,
        grip_rot: F64,
        grip_pos: F64,
        grip_lin_vel: F64,
        grip_ang_vel: F64,
        obj_pos: F64,
        obj_rot: F64,
        obj_lin_vel: F64,
        obj_ang_vel: F64,
        dt_s: float,
        external_wrench: F64,
        max_rel_speed_m_s: float = LINEAR_MAX_REL_SPEED_M_S,
        max_rel_rate_rad_s: float = LINEAR_MAX_REL_RATE_RAD_S,
    ) -> PatchStep | None:
        """One implicit step on the last full step's linearisation, without the per-point update.

        Valid only right after a full :meth:`step_gripper` (one linear step in a row), with the fingers
        still and the object nearly at rest relative to the gripper (below ``max_rel_speed_m_s`` and
        ``max_rel_rate_rad_s``); returns None otherwise, and the caller does a full step. The patch
        wrench is the last predicted end-of-step wrench corrected for the difference between the
        object's predicted and actual velocity, then advanced by the same backward-Euler solve. The
        anchors are not moved: a point that would start to slip does so at the next full step, one
        step late. The per-point forces of :attr:`last` stay those of the full step.
        """
        if self.kernel == "numba":
            return self._linear_compiled(
                grip_rot, grip_pos, grip_lin_vel, grip_ang_vel, obj_pos, obj_lin_vel, obj_ang_vel, dt_s,
                external_wrench, max_rel_speed_m_s, max_rel_rate_rad_s,
            )  # fmt: skip
        if not self.linear_ok or self._lin is None or self._H is None:
            return None
        if self.last is None or len(self.last.idx) == 0:
            return None
        Rg = grip_rot
        x = (obj_pos - grip_pos) @ Rg
        w_o = obj_ang_vel @ Rg
        dw = w_o - grip_ang_vel @ Rg
        dv = (obj_lin_vel - grip_lin_vel) @ Rg - _cross3(grip_ang_vel @ Rg, x)
        if float(dv @ dv) > max_rel_speed_m_s**2 or float(dw @ dw) > max_rel_rate_rad_s**2:
            return None
        self.linear_ok = False
        F_w, T_w, F1_w_prev, v_pred, w_pred = self._lin
        H = self._H
        e = np.concatenate([(obj_lin_vel - v_pred) @ Rg, (obj_ang_vel - w_pred) @ Rg])
        W_now = np.concatenate([F_w @ Rg, T_w @ Rg]) - (H @ e) / dt_s
        rel_twist = np.concatenate([dv, dw])
        W_end0 = W_now - (dt_s / (dt_s * self.pad.normal_damping_s + dt_s * dt_s)) * (H @ rel_twist)
        ext = (external_wrench.reshape(2, 3) @ Rg).ravel()
        dV = self._A_inv @ (dt_s * (W_end0 + ext))
        W_end = W_end0 - H @ dV / dt_s
        F_end_w = Rg @ W_end[:3]
        F1_w = F1_w_prev + 0.5 * (F_end_w - F_w)
        wrench = np.empty(6)
        wrench[:3] = F_end_w
        wrench[3:] = Rg @ W_end[3:]
        pad_force = np.empty((2, 3))
        pad_force[0] = F1_w - F_end_w
        pad_force[1] = -F1_w
        prev = self.last
        step = PatchStep(
            prev.idx, prev.stick, wrench, pad_force, lazy=lambda: prev.force_on_object_n, normals=prev.normals
        )
        self.last = step
        return step

    def _step_compiled(
        self, Rg: F64, grip_pos: F64, grip_lin_vel: F64, grip_ang_vel: F64, half_width_m: float,
        finger_speed_m_s: float, obj_pos: F64, obj_rot: F64, obj_lin_vel: F64, obj_ang_vel: F64, mu: float,
        dt_s: float, mass_kg: float, inertia_diag: F64, external_wrench: F64 | None, implicit: bool,
    ) -> PatchStep:  # fmt: skip
        """:meth:`step_gripper` through the compiled kernel (same state, same results)."""
        idx, stick, pts, out = _kernel.full_step(
            Rg, grip_pos, grip_lin_vel, grip_ang_vel, float(half_width_m), float(finger_speed_m_s),
            obj_pos, obj_rot, obj_lin_vel, obj_ang_vel, float(mu), float(dt_s), float(mass_kg),
            inertia_diag, self._zero6 if external_wrench is None else external_wrench,
            external_wrench is not None, bool(implicit), *self.kernel_args,
        )  # fmt: skip
        step = self.compiled_result(idx, stick, pts, out, self._last_dV.copy(), mu, dt_s, implicit)
        if implicit and len(idx):
            self.linear_ok = self._proportional
        self.last = step
        return step

    def compiled_result(
        self, idx: NDArray[np.intp], stick: NDArray[np.bool_], pts: F64, out: F64, dV: F64, mu: float,
        dt_s: float, implicit: bool,
    ) -> PatchStep:  # fmt: skip
        """The :class:`PatchStep` of a compiled full step's outputs (``dV``: the object's velocity
        change over it, which the per-point forces are computed from when asked)."""
        wrench, pad_force, Nc = out[:6], out[6:].reshape(2, 3), pts[:, 0:3]
        if len(idx) == 0:
            return PatchStep(idx, stick, wrench, pad_force, f=np.zeros((0, 3)), normals=Nc)
        if not implicit:
            return PatchStep(idx, stick, wrench, pad_force, f=pts[:, 3:4] * Nc + pts[:, 4:7], normals=Nc)
        kn, cn = self.kn, self.cn

        def per_point() -> F64:
            return np.asarray(_kernel.per_point_forces(dV, pts, dt_s, kn, cn, mu))

        return PatchStep(idx, stick, wrench, pad_force, lazy=per_point, normals=Nc)

    def linear_result(self, out: F64, prev: PatchStep) -> PatchStep:
        """The :class:`PatchStep` of a compiled linear step's outputs after the full step ``prev``."""
        return PatchStep(
            prev.idx, prev.stick, out[:6], out[6:].reshape(2, 3), lazy=lambda: prev.force_on_object_n,
            normals=prev.normals,
        )  # fmt: skip

    def _linear_compiled(
        self, Rg: F64, grip_pos: F64, grip_lin_vel: F64, grip_ang_vel: F64, obj_pos: F64, obj_lin_vel: F64,
        obj_ang_vel: F64, dt_s: float, external_wrench: F64, max_speed: float, max_rate: float,
    ) -> PatchStep | None:  # fmt: skip
        """:meth:`step_linear` through the compiled kernel."""
        if not self.linear_ok or self._istate[_kernel.HAVE_H] == 0:
            return None
        prev = self.last
        if prev is None or len(prev.idx) == 0:
            return None
        ok, out = _kernel.linear_step(
            Rg, grip_lin_vel, grip_ang_vel, obj_pos, grip_pos, obj_lin_vel, obj_ang_vel, float(dt_s),
            external_wrench, self.pad.normal_damping_s, float(max_speed), float(max_rate), self._H_buf,
            self._A_inv_buf, self._lin_buf,
        )  # fmt: skip
        if not ok:
            return None
        self.linear_ok = False
        step = self.linear_result(out, prev)
        self.last = step
        return step

    def _implicit(
        self,
        f: F64,
        fn: F64,
        ft: F64,
        r: F64,
        Nc: F64,
        vrel: F64,
        vn: F64,
        stick: NDArray[np.bool_],
        k1: int,
        mu: float,
        dt: float,
        mass: float,
        inertia: F64,
        ext: F64 | None,
        rel_twist: F64,
    ) -> tuple[F64, F64, Any]:
        """Backward-Euler step of the object against the patch (linearised about the current state).

        Per point the stiffness is K_i = a_i I + b_i n n^T (a = k_t while sticking, else 0; a + b = k_n),
        the damping likewise; the object's 6-vector velocity change dV solves
        (M + dt C + dt^2 K) dV = dt (W + W_ext) - dt^2 sum J_i^T K_i v_rel,i,   J_i = [I, -[r_i]x],
        (M the object's mass matrix),
        and the patch wrench over the step is the end-of-step one, W - dt sum J^T K v_rel - (dt K + C) dV.
        With equal normal and shear damping times (C = tau K) the sums reduce to the 6 x 6 matrix
        H = sum J^T (dt C + dt^2 K) J and the object's twist relative to the gripper; H is rebuilt when the
        set of contact or sticking points changes, else every few steps.
        Returns (that wrench in G, the pad-1 share of its force, a function giving the per-point forces).
        """
        ka = self.kt * stick
        ca = self.ct * stick
        n_stick = int(np.count_nonzero(stick))
        key = (len(fn), n_stick)
        k0 = self._H_key
        if (
            self._H is None
            or self._H_age >= 8
            or not self._proportional
            or abs(key[0] - k0[0]) > 0.03 * k0[0] + 1
            or abs(key[1] - k0[1]) > 0.05 * k0[0] + 1
        ):
            wa = dt * ca + (dt * dt) * ka
            wb = (dt * self.cn + dt * dt * self.kn) - wa
            Sa = wa.sum()
            Sar = wa @ r
            Sarr = (r * wa[:, None]).T @ r
            H: F64 = np.empty((6, 6))
            H[:3, :3] = Sa * _I3
            sk = _skew(Sar)
            H[:3, 3:] = -sk
            H[3:, :3] = sk
            H[3:, 3:] = np.trace(Sarr) * _I3 - Sarr
            g = np.concatenate([Nc, _cross_rows(r, Nc)], axis=1)
            H += (g * wb[:, None]).T @ g
            A = H.copy()
            A[:3, :3] += mass * _I3
            A[3:, 3:] += inertia
            self._H, self._H_key, self._H_age = H, key, 0
            self._A_inv = np.asarray(np.linalg.inv(A), dtype=np.float64)
        else:
            H = self._H
            self._H_age += 1
        A_inv = self._A_inv
        # force and torque about the centre of mass in one product: [1, r]^T f
        n = len(fn)
        ra = self._r_aug[:n]
        ra[:, 1:] = r
        M = ra.T @ f
        W = np.array([M[0, 0], M[0, 1], M[0, 2], M[2, 2] - M[3, 1], M[3, 0] - M[1, 2], M[1, 1] - M[2, 0]])
        W_end0 = np.empty(6)
        if self._proportional:
            # sum J^T K vrel = K6 (relative twist), K6 = H / (dt tau + dt^2)
            W_end0[:] = W - (dt / (dt * self.pad.normal_damping_s + dt * dt)) * (H @ rel_twist)
        else:
            kv = vrel * ka[:, None] + ((self.kn - ka) * vn)[:, None] * Nc
            W_end0[:3] = W[:3] - dt * kv.sum(axis=0)
            W_end0[3:] = W[3:] - dt * _sum_cross(r, kv)
        rhs = W_end0 if ext is None else W_end0 + ext
        dV = A_inv @ (dt * rhs)
        W_end = W_end0 - H @ dV / dt
        # pad 1's share: its current force plus half the implicit correction (the pads' split of the
        # correction is not needed for the dynamics; the two shares always sum to the applied force)
        F1 = self._ones[: len(fn) - k1] @ f[k1:] + 0.5 * (W_end[:3] - W[:3])
        self._last_dV = dV
        kn, cn = self.kn, self.cn

        def per_point() -> F64:
            dvel = dV[:3] + r @ _skew(dV[3:]).T
            du = vrel + dvel
            dun = np.einsum("ij,ij->i", du, Nc)
            dvn = np.einsum("ij,ij->i", dvel, Nc)
            fn_new = np.maximum(fn - (dt * kn) * dun - cn * dvn, 0.0)
            ft_new = ft - (
                (dt * ka)[:, None] * (du - dun[:, None] * Nc) + ca[:, None] * (dvel - dvn[:, None] * Nc)
            )
            ft_mag = np.sqrt(np.einsum("ij,ij->i", ft_new, ft_new))
            cap = mu * fn_new
            over = ft_mag > cap
            if over.any():
                ft_new[over] *= (cap[over] / np.maximum(ft_mag[over], 1e-300))[:, None]
            return fn_new[:, None] * Nc + ft_new

        return W_end, F1, per_point

    # -- sensor view -------------------------------------------------------------------------------
    def measured_arrays(
        self, z: F64, sigma_f: float, sigma_d: float
    ) -> tuple[list[tuple[F64, ...]], tuple[float, float]]:
        """Per pad, the frame's arrays as the sensor reports them: (force N, displacement mm,
        normals, marker positions mm: each N x 3; resultant force, resultant moment: each 1 x 3).
        The forces and displacements of :meth:`sensor_arrays` get Gaussian noise of ``sigma_f`` and
        ``sigma_d`` from the standard normals ``z``: per pad its forces' 3 N values (when
        ``sigma_f`` > 0), then its displacements' (when ``sigma_d`` > 0), each as
        ``x + Generator.normal(0, sigma)`` would add them. Also, over both pads, the measured
        (sum |f_t,i|, sum |f_n,i|) of the points that slip, |f_t,i| de-biased for ``sigma_f``
        (:func:`measured_sums`): the truth ``GroundTruth.slip_points_force_n`` reports."""
        if self.kernel == "numba":
            idx, f, Nc = self._contact_arrays()
            stick = self.last.stick if self.last is not None else np.zeros(0, dtype=np.bool_)
            force, disp, normals, pos, rf, rm, slip = _kernel.measured_frames(
                idx, stick, f, Nc, self._dome_normals(), self._pad_rot_g, self.kn_pad, self.kt_pad, z,
                float(sigma_f), float(sigma_d), self.ref_mm,
            )  # fmt: skip
            return [(force[k], disp[k], normals[k], pos[k], rf[k], rm[k]) for k in range(2)], (
                float(slip[0]),
                float(slip[1]),
            )
        out: list[tuple[F64, ...]] = []
        m = len(z) // 2
        sums = np.zeros(2)
        for k, ((force, disp, normals), mask) in enumerate(zip(self.sensor_arrays(), self.slipping_points(),
                                                               strict=True)):  # fmt: skip
            zk = z[k * m : (k + 1) * m]
            if sigma_f > 0:
                force = force + sigma_f * zk[: force.size].reshape(force.shape)
            if sigma_d > 0:
                disp = disp + sigma_d * zk[zk.size - disp.size :].reshape(disp.shape)
            positions = self.ref_mm + disp
            out.append((force, disp, normals, positions, force.sum(axis=0, keepdims=True),
                        _sum_cross(positions, force)[None, :]))  # fmt: skip
            sums += measured_sums(force[mask], normals[mask], sigma_f)
        return out, (float(sums[0]), float(sums[1]))

    def _contact_arrays(self) -> tuple[NDArray[np.intp], F64, F64]:
        """The last step's contact indices, per-point forces on the object and normals, C-ordered
        (the compiled kernels' one signature)."""
        st = self.last
        if st is None:
            return np.zeros(0, dtype=np.intp), np.zeros((0, 3)), np.zeros((0, 3))
        return st.idx, np.ascontiguousarray(st.force_on_object_n), np.ascontiguousarray(st.normals)

    def _dome_normals(self) -> F64:
        if self._sensor_normals is None:  # the dome's, once per layout
            self._sensor_normals = _kernel.sensor_normals(self._N_g, self._pad_rot_g)
        return self._sensor_normals

    def sensor_arrays(self) -> list[tuple[F64, F64, F64]]:
        """Per pad, in the sensor frame: (force on the sensor N x 3 in N, elastomer displacement N x 3
        in mm, surface normals N x 3: the dome's, or the conformed surface's where in contact)."""
        if self.kernel == "numba":
            idx, f, Nc = self._contact_arrays()
            force, disp, normals = _kernel.sensor_arrays(
                idx, f, Nc, self._dome_normals(), self._pad_rot_g, self.kn_pad, self.kt_pad
            )
            return [(force[0], disp[0], normals[0]), (force[1], disp[1], normals[1])]
        n = self.n_per_pad
        force_g = np.zeros((2 * n, 3))
        disp_g = np.zeros((2 * n, 3))
        normals_g = self._N_g.copy()
        st = self.last
        if st is not None and len(st.idx):
            Nc = st.normals
            normals_g[st.idx] = Nc
            fon = -st.force_on_object_n  # force on the sensor
            fnn = np.einsum("ij,ij->i", fon, Nc)  # negative: pressed
            ftt = fon - fnn[:, None] * Nc
            force_g[st.idx] = fon
            # the elastomer is pushed in by the pad's share of the normal compliance and dragged by shear
            disp_g[st.idx] = (fnn / self.kn_pad)[:, None] * Nc + ftt / self.kt_pad
        out = []
        for k in range(2):
            sl = slice(k * n, (k + 1) * n)
            R = self._pad_rot_g[k]
            out.append((force_g[sl] @ R, disp_g[sl] @ R * 1e3, normals_g[sl] @ R))
        return out

    def _pad_truth(self) -> NDArray[np.float64] | None:
        """The last step's noise-free per-pad truth as rows of a 4 x 2 array (F_n, F_t, stick
        fraction, slip load fraction; see :func:`twin.sim.patch_kernel.pad_truth`), None without
        contact; computed once per step."""
        st = self.last
        if st is None or len(st.idx) == 0:
            return None
        cached = self._truth
        if cached is not None and cached[0] is st:
            return cached[1]
        k1 = int(np.searchsorted(st.idx, self.n_per_pad))  # the left pad's points come first
        if self.kernel == "numba":
            rows = _kernel.pad_truth(st.force_on_object_n, st.normals, st.stick, k1)
        else:
            fn = np.einsum("ij,ij->i", st.force_on_object_n, st.normals)
            ft = np.linalg.norm(st.force_on_object_n - fn[:, None] * st.normals, axis=1)
            rows = np.zeros((4, 2))
            for k, sl in enumerate((slice(0, k1), slice(k1, None))):
                a = np.abs(fn[sl])
                tot = float(a.sum())
                cnt = len(st.stick[sl])
                rows[:, k] = (
                    float(fn[sl].sum()),
                    float(ft[sl].sum()),
                    float(np.count_nonzero(st.stick[sl])) / cnt if cnt else 1.0,
                    float(a[~st.stick[sl]].sum()) / tot if tot > 0.0 else 0.0,
                )
        self._truth = (st, rows)
        return rows

    def pad_normal_tangential_n(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Per pad (F_n = sum f_n,i, F_t = sum |f_t,i|) of the last step, noise-free."""
        rows = self._pad_truth()
        if rows is None:
            return (0.0, 0.0), (0.0, 0.0)
        return (float(rows[0, 0]), float(rows[0, 1])), (float(rows[1, 0]), float(rows[1, 1]))

    def slip_load_fraction(self) -> tuple[float, float]:
        """Per pad, the share of F_n carried by the slipping points (0.0 without contact)."""
        rows = self._pad_truth()
        return (0.0, 0.0) if rows is None else (float(rows[3, 0]), float(rows[3, 1]))

    def slipping_points(self, step: PatchStep | None = None) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Per pad, a mask over its grid points: True where the point is in contact and slips, at the
        last step or at ``step``."""
        n = self.n_per_pad
        mask = np.zeros(2 * n, dtype=bool)
        st = self.last if step is None else step
        if st is not None and len(st.idx):
            mask[st.idx[~st.stick]] = True
        return mask[:n], mask[n:]

    def stick_fraction(self) -> tuple[float, float]:
        """Fraction of the points in contact that stick, per pad (1.0 without contact)."""
        rows = self._pad_truth()
        return (1.0, 1.0) if rows is None else (float(rows[2, 0]), float(rows[2, 1]))
