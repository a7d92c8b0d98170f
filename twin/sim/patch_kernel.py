"""The patch model's per-point step compiled with numba: the same equations as the numpy path of
:class:`twin.sim.patch.PatchModel`, which stays the reference the tests compare against point by
point.

The numpy path spends most of its time between operations: a step is some sixty numpy calls on
arrays of a few hundred points, each costing microseconds of dispatch. Here a step is one call
that loops over the points once. The functions are compiled on first use and cached on disk
(numba's ``cache=True``), so a new process loads them instead of compiling again.

Shapes are coded as integers (:data:`SHAPE_CODES`) with three parameters: the radius (sphere),
the radius and half height (cylinder), the half extents (box) or the semi-axes (ellipsoid).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "SHAPE_CODES",
    "full_step",
    "linear_step",
    "measured_frames",
    "per_point_forces",
    "sensor_arrays",
    "sensor_normals",
]

SHAPE_CODES = {"sphere": 0, "cylinder": 1, "box": 2, "ellipsoid": 3}

# integer state (PatchModel._istate): have a candidate reference, its age, number of candidates,
# have H, the key H was built for (contact points, sticking points), H's age
HAVE_REF, CAND_AGE, N_CAND, HAVE_H, KEY_N, KEY_STICK, H_AGE = range(7)
# float state (PatchModel._fstate): the candidate reference (x, Ro row-major, half width), then the
# half width the pad points were last placed at
REF_X, REF_RO, REF_HW, HALF_WIDTH = 0, 3, 12, 13


@njit(cache=True, inline="always")
def _vR(v, R, j):
    """Component j of the row vector v times R (v @ R)."""
    return v[0] * R[0, j] + v[1] * R[1, j] + v[2] * R[2, j]


@njit(cache=True, inline="always")
def _in_gripper(Rg, grip_pos, grip_lin_vel, grip_ang_vel, obj_pos, obj_lin_vel, obj_ang_vel):
    """The object's position and velocity relative to the TCP, and both angular velocities, in the
    gripper frame G: (x, v, w_object, w_gripper)."""
    d = obj_pos - grip_pos
    dvl = obj_lin_vel - grip_lin_vel
    x = np.empty(3)
    v = np.empty(3)
    w_o = np.empty(3)
    w_g = np.empty(3)
    for j in range(3):
        x[j] = _vR(d, Rg, j)
        w_o[j] = _vR(obj_ang_vel, Rg, j)
        w_g[j] = _vR(grip_ang_vel, Rg, j)
        v[j] = _vR(dvl, Rg, j)
    return x, v, w_o, w_g


@njit(cache=True, inline="always")
def _sub_cross(a, w, x):
    """a -= w x x, in place."""
    a[0] -= w[1] * x[2] - w[2] * x[1]
    a[1] -= w[2] * x[0] - w[0] * x[2]
    a[2] -= w[0] * x[1] - w[1] * x[0]


@njit(cache=True, inline="always")
def _sdf(code: int, p: np.ndarray, q0: float, q1: float, q2: float) -> float:
    if code == 0:
        return math.sqrt(q0 * q0 + q1 * q1 + q2 * q2) - p[0]
    if code == 1:
        return max(math.sqrt(q0 * q0 + q1 * q1) - p[0], abs(q2) - p[1])
    if code == 2:
        return max(abs(q0) - p[0], abs(q1) - p[1], abs(q2) - p[2])
    e0, e1, e2 = q0 / p[0], q1 / p[1], q2 / p[2]
    k0 = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    e0, e1, e2 = e0 / p[0], e1 / p[1], e2 / p[2]
    k1 = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return k0 * (k0 - 1.0) / max(k1, 1e-12)


@njit(cache=True, inline="always")
def _outward(code: int, p: np.ndarray, q0: float, q1: float, q2: float) -> tuple[float, float, float]:
    if code == 0:
        s = 1.0 / max(math.sqrt(q0 * q0 + q1 * q1 + q2 * q2), 1e-12)
        return q0 * s, q1 * s, q2 * s
    if code == 1:
        rho = math.sqrt(q0 * q0 + q1 * q1)
        if (rho - p[0]) >= (abs(q2) - p[1]):
            s = 1.0 / max(rho, 1e-12)
            return q0 * s, q1 * s, 0.0
        return 0.0, 0.0, float(np.sign(q2))
    if code == 2:
        d0, d1, d2 = abs(q0) - p[0], abs(q1) - p[1], abs(q2) - p[2]
        if d0 >= d1 and d0 >= d2:
            return float(np.sign(q0)), 0.0, 0.0
        if d1 >= d2:
            return 0.0, float(np.sign(q1)), 0.0
        return 0.0, 0.0, float(np.sign(q2))
    v0, v1, v2 = q0 / p[0] ** 2, q1 / p[1] ** 2, q2 / p[2] ** 2
    s = 1.0 / max(math.sqrt(v0 * v0 + v1 * v1 + v2 * v2), 1e-12)
    return v0 * s, v1 * s, v2 * s


@njit(cache=True)
def full_step(
    Rg, grip_pos, grip_lin_vel, grip_ang_vel, half_width, finger_speed,
    obj_pos, obj_rot, obj_lin_vel, obj_ang_vel, mu, dt, mass, inertia_diag, ext, has_ext, implicit,
    base_g, sign, N_g, n_per_pad, shape, shape_p, margin, slip_tie, kn, cn, kt, ct, tau_n, proportional,
    P, fstate, istate, cand, N_cand, in_contact, anchors, H, A_inv, last_dV, lin,
):  # fmt: skip
    """One full step of :meth:`PatchModel.step_gripper`; updates the state arrays in place.

    Returns (idx, stick, the per-point rows (see ``pts`` below), the wrench on the object and the
    force on each pad, in the world frame).
    """
    n2 = P.shape[0]
    if half_width != fstate[HALF_WIDTH]:
        for k in range(n2):
            P[k, 1] = base_g[k, 1] + sign[k] * half_width
        fstate[HALF_WIDTH] = half_width
    x, c0, w_o, w_g = _in_gripper(Rg, grip_pos, grip_lin_vel, grip_ang_vel, obj_pos, obj_lin_vel, obj_ang_vel)
    Ro = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            Ro[a, b] = Rg[0, a] * obj_rot[0, b] + Rg[1, a] * obj_rot[1, b] + Rg[2, a] * obj_rot[2, b]
    refresh = istate[HAVE_REF] == 0 or istate[CAND_AGE] >= 24 or abs(half_width - fstate[REF_HW]) > 1.5e-4
    if not refresh:
        dx = 0.0
        tr = 0.0
        for j in range(3):
            dx += (x[j] - fstate[REF_X + j]) ** 2
        for a in range(3):
            for b in range(3):
                tr += Ro[a, b] * fstate[REF_RO + 3 * a + b]
        refresh = dx > 2.25e-8 or 3.0 - tr > 1e-5
    depth_c = np.empty(n2)
    q = np.empty((n2, 3))
    if refresh:
        nc = 0
        for k in range(n2):
            p0, p1, p2 = P[k, 0] - x[0], P[k, 1] - x[1], P[k, 2] - x[2]
            q0 = p0 * Ro[0, 0] + p1 * Ro[1, 0] + p2 * Ro[2, 0]
            q1 = p0 * Ro[0, 1] + p1 * Ro[1, 1] + p2 * Ro[2, 1]
            q2 = p0 * Ro[0, 2] + p1 * Ro[1, 2] + p2 * Ro[2, 2]
            dk = _sdf(shape, shape_p, q0, q1, q2)
            if dk < margin:
                cand[nc] = k
                q[nc, 0], q[nc, 1], q[nc, 2] = q0, q1, q2
                depth_c[nc] = -dk
                # the elastomer conforms to the object where it touches (the dome's normal where
                # the two differ by more than 60 degrees)
                o0, o1, o2 = _outward(shape, shape_p, q0, q1, q2)
                m0 = -(o0 * Ro[0, 0] + o1 * Ro[0, 1] + o2 * Ro[0, 2])
                m1 = -(o0 * Ro[1, 0] + o1 * Ro[1, 1] + o2 * Ro[1, 2])
                m2 = -(o0 * Ro[2, 0] + o1 * Ro[2, 1] + o2 * Ro[2, 2])
                if m0 * N_g[k, 0] + m1 * N_g[k, 1] + m2 * N_g[k, 2] < 0.5:
                    m0, m1, m2 = N_g[k, 0], N_g[k, 1], N_g[k, 2]
                N_cand[nc, 0], N_cand[nc, 1], N_cand[nc, 2] = m0, m1, m2
                nc += 1
            else:
                in_contact[k] = False
        istate[N_CAND] = nc
        istate[HAVE_REF] = 1
        istate[CAND_AGE] = 0
        for j in range(3):
            fstate[REF_X + j] = x[j]
        for a in range(3):
            for b in range(3):
                fstate[REF_RO + 3 * a + b] = Ro[a, b]
        fstate[REF_HW] = half_width
    else:
        nc = istate[N_CAND]
        istate[CAND_AGE] += 1
        for i in range(nc):
            k = cand[i]
            p0, p1, p2 = P[k, 0] - x[0], P[k, 1] - x[1], P[k, 2] - x[2]
            q0 = p0 * Ro[0, 0] + p1 * Ro[1, 0] + p2 * Ro[2, 0]
            q1 = p0 * Ro[0, 1] + p1 * Ro[1, 1] + p2 * Ro[2, 1]
            q2 = p0 * Ro[0, 2] + p1 * Ro[1, 2] + p2 * Ro[2, 2]
            q[i, 0], q[i, 1], q[i, 2] = q0, q1, q2
            depth_c[i] = -_sdf(shape, shape_p, q0, q1, q2)
    # contact points, new anchors
    n = 0
    for i in range(nc):
        k = cand[i]
        if depth_c[i] > 0.0:
            if not in_contact[k]:
                anchors[k, 0], anchors[k, 1], anchors[k, 2] = q[i, 0], q[i, 1], q[i, 2]
            in_contact[k] = True
            n += 1
        else:
            in_contact[k] = False
    idx = np.empty(n, dtype=np.intp)
    dc = np.empty(n)
    j = 0
    for i in range(nc):
        if depth_c[i] > 0.0:
            idx[j] = cand[i]
            dc[j] = depth_c[i]
            j += 1
    stick = np.ones(n, dtype=np.bool_)
    # per point, one row: normal (0:3), f_n (3), tangential force (4:7), r (7:10), v_rel (10:13),
    # shear stiffness and damping (13, 14)
    pts = np.empty((n, 15))
    Nc = pts[:, 0:3]
    fn = pts[:, 3]
    ft = pts[:, 4:7]
    r = pts[:, 7:10]
    vrel = pts[:, 10:13]
    ka = pts[:, 13]
    ca = pts[:, 14]
    j = 0
    for i in range(nc):
        if depth_c[i] > 0.0:
            Nc[j, 0], Nc[j, 1], Nc[j, 2] = N_cand[i, 0], N_cand[i, 1], N_cand[i, 2]
            j += 1
    out = np.zeros(12)  # wrench on the object (world), then the force on each pad (world)
    if n == 0:
        return idx, stick, pts, out
    _sub_cross(c0, w_o, x)  # the object's centre velocity relative to G, less its rotation about x
    dw0, dw1, dw2 = w_o[0] - w_g[0], w_o[1] - w_g[1], w_o[2] - w_g[2]
    rotating = max(abs(dw0), abs(dw1), abs(dw2)) > 1e-4
    # Ro^T columns: anchors (object frame) back to G
    n_stick = 0
    for i in range(n):
        k = idx[i]
        n0, n1, n2_ = Nc[i, 0], Nc[i, 1], Nc[i, 2]
        pc0, pc1, pc2 = P[k, 0], P[k, 1], P[k, 2]
        r[i, 0], r[i, 1], r[i, 2] = pc0 - x[0], pc1 - x[1], pc2 - x[2]
        if rotating:
            v0 = dw1 * pc2 - dw2 * pc1 + c0[0]
            v1 = dw2 * pc0 - dw0 * pc2 + c0[1]
            v2 = dw0 * pc1 - dw1 * pc0 + c0[2]
        else:
            v0, v1, v2 = c0[0], c0[1], c0[2]
        if k < n_per_pad:
            v1 -= finger_speed
        else:
            v1 += finger_speed
        vrel[i, 0], vrel[i, 1], vrel[i, 2] = v0, v1, v2
        vn = v0 * n0 + v1 * n1 + v2 * n2_
        f_n = max(kn * dc[i] - cn * vn, 0.0)
        fn[i] = f_n
        a0, a1, a2 = anchors[k, 0], anchors[k, 1], anchors[k, 2]
        u0 = a0 * Ro[0, 0] + a1 * Ro[0, 1] + a2 * Ro[0, 2] + (x[0] - pc0)
        u2 = a0 * Ro[2, 0] + a1 * Ro[2, 1] + a2 * Ro[2, 2] + (x[2] - pc2)
        # the grasp-axis part of the displacement is the squeeze itself (see the numpy path)
        un = u0 * n0 + u2 * n2_
        ut0, ut1, ut2 = u0 - un * n0, -un * n1, u2 - un * n2_
        t0, t1, t2 = -kt * ut0, -kt * ut1, -kt * ut2
        fe = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        cap = mu * f_n
        if fe > cap + slip_tie:
            stick[i] = False
            scale = min(cap / max(fe, 1e-300), 1.0)
            t0, t1, t2 = t0 * scale, t1 * scale, t2 * scale
            s1 = scale - 1.0
            e0, e1, e2 = ut0 * s1, ut1 * s1, ut2 * s1
            anchors[k, 0] = a0 + (e0 * Ro[0, 0] + e1 * Ro[1, 0] + e2 * Ro[2, 0])
            anchors[k, 1] = a1 + (e0 * Ro[0, 1] + e1 * Ro[1, 1] + e2 * Ro[2, 1])
            anchors[k, 2] = a2 + (e0 * Ro[0, 2] + e1 * Ro[1, 2] + e2 * Ro[2, 2])
            ka[i] = 0.0
            ca[i] = 0.0
        else:
            n_stick += 1
            ka[i] = kt
            ca[i] = ct
            if ct > 0.0:
                # shear damping of the sticking points, without the squeeze's own motion
                vn_sh = v0 * n0 + v2 * n2_
                t0 -= ct * v0 - ct * vn_sh * n0
                t1 -= -ct * vn_sh * n1
                t2 -= ct * v2 - ct * vn_sh * n2_
        ft[i, 0], ft[i, 1], ft[i, 2] = t0, t1, t2
    # force and torque about the centre of mass, and pad 1's share of the force
    W = np.zeros(6)
    F1 = np.zeros(3)
    for i in range(n):
        f0 = fn[i] * Nc[i, 0] + ft[i, 0]
        f1 = fn[i] * Nc[i, 1] + ft[i, 1]
        f2 = fn[i] * Nc[i, 2] + ft[i, 2]
        W[0] += f0
        W[1] += f1
        W[2] += f2
        W[3] += r[i, 1] * f2 - r[i, 2] * f1
        W[4] += r[i, 2] * f0 - r[i, 0] * f2
        W[5] += r[i, 0] * f1 - r[i, 1] * f0
        if idx[i] >= n_per_pad:
            F1[0] += f0
            F1[1] += f1
            F1[2] += f2
    if implicit:
        W_end, F1 = _implicit(
            W, F1, fn, r, Nc, vrel, ka, ca, n_stick, x, Ro, Rg, w_o, w_g, c0, mu, dt, mass, inertia_diag,
            ext, has_ext, kn, cn, tau_n, proportional, istate, H, A_inv, last_dV,
        )  # fmt: skip
        for jj in range(3):
            lin[jj] = Rg[jj, 0] * W_end[0] + Rg[jj, 1] * W_end[1] + Rg[jj, 2] * W_end[2]
            lin[3 + jj] = Rg[jj, 0] * W_end[3] + Rg[jj, 1] * W_end[4] + Rg[jj, 2] * W_end[5]
            lin[6 + jj] = Rg[jj, 0] * F1[0] + Rg[jj, 1] * F1[1] + Rg[jj, 2] * F1[2]
            lin[9 + jj] = obj_lin_vel[jj] + (
                Rg[jj, 0] * last_dV[0] + Rg[jj, 1] * last_dV[1] + Rg[jj, 2] * last_dV[2]
            )
            lin[12 + jj] = obj_ang_vel[jj] + (
                Rg[jj, 0] * last_dV[3] + Rg[jj, 1] * last_dV[4] + Rg[jj, 2] * last_dV[5]
            )
        W = W_end
    for jj in range(3):
        Fw = Rg[jj, 0] * W[0] + Rg[jj, 1] * W[1] + Rg[jj, 2] * W[2]
        F1w = Rg[jj, 0] * F1[0] + Rg[jj, 1] * F1[1] + Rg[jj, 2] * F1[2]
        out[jj] = Fw
        out[3 + jj] = Rg[jj, 0] * W[3] + Rg[jj, 1] * W[4] + Rg[jj, 2] * W[5]
        out[6 + jj] = F1w - Fw
        out[9 + jj] = -F1w
    return idx, stick, pts, out


@njit(cache=True, inline="always")
def _implicit_solve(A_inv, H, W_end0, rhs, dt, dV):
    """The implicit step's velocity change dV = A^-1 (dt rhs), written into ``dV``, and the
    end-of-step wrench W_end0 - H dV / dt it leaves (returned)."""
    for a in range(6):
        acc = 0.0
        for b in range(6):
            acc += A_inv[a, b] * (dt * rhs[b])
        dV[a] = acc
    W_end = np.empty(6)
    for a in range(6):
        acc = 0.0
        for b in range(6):
            acc += H[a, b] * dV[b]
        W_end[a] = W_end0[a] - acc / dt
    return W_end


@njit(cache=True)
def _implicit(
    W, F1, fn, r, Nc, vrel, ka, ca, n_stick, x, Ro, Rg, w_o, w_g, c0, mu, dt, mass, inertia_diag,
    ext, has_ext, kn, cn, tau_n, proportional, istate, H, A_inv, last_dV,
):  # fmt: skip
    """The backward-Euler solve of :meth:`PatchModel._implicit`; returns (end-of-step wrench in G,
    pad 1's share of its force)."""
    n = fn.shape[0]
    kn0, ks0 = istate[KEY_N], istate[KEY_STICK]
    if (
        istate[HAVE_H] == 0
        or istate[H_AGE] >= 8
        or not proportional
        or abs(n - kn0) > 0.03 * kn0 + 1
        or abs(n_stick - ks0) > 0.05 * kn0 + 1
    ):
        H[:, :] = 0.0
        Sa = 0.0
        Sar = np.zeros(3)
        Sarr = np.zeros((3, 3))
        wn = dt * cn + dt * dt * kn
        for i in range(n):
            wa = dt * ca[i] + (dt * dt) * ka[i]
            wb = wn - wa
            Sa += wa
            g = np.empty(6)
            for a in range(3):
                Sar[a] += wa * r[i, a]
                for b in range(3):
                    Sarr[a, b] += r[i, a] * wa * r[i, b]
                g[a] = Nc[i, a]
            g[3] = r[i, 1] * Nc[i, 2] - r[i, 2] * Nc[i, 1]
            g[4] = r[i, 2] * Nc[i, 0] - r[i, 0] * Nc[i, 2]
            g[5] = r[i, 0] * Nc[i, 1] - r[i, 1] * Nc[i, 0]
            for a in range(6):  # H is symmetric: the upper triangle here, mirrored below
                ga = g[a] * wb
                for b in range(a, 6):
                    H[a, b] += ga * g[b]
        for a in range(6):
            for b in range(a):
                H[a, b] = H[b, a]
        trace = Sarr[0, 0] + Sarr[1, 1] + Sarr[2, 2]
        sk = np.array([[0.0, -Sar[2], Sar[1]], [Sar[2], 0.0, -Sar[0]], [-Sar[1], Sar[0], 0.0]])
        for a in range(3):
            H[a, a] += Sa
            for b in range(3):
                H[a, 3 + b] += -sk[a, b]
                H[3 + a, b] += sk[a, b]
                H[3 + a, 3 + b] += (trace if a == b else 0.0) - Sarr[a, b]
        A = H.copy()
        for a in range(3):
            A[a, a] += mass
            for b in range(3):
                A[3 + a, 3 + b] += Ro[a, 0] * inertia_diag[0] * Ro[b, 0] + (
                    Ro[a, 1] * inertia_diag[1] * Ro[b, 1] + Ro[a, 2] * inertia_diag[2] * Ro[b, 2]
                )
        A_inv[:, :] = np.linalg.inv(A)
        istate[HAVE_H] = 1
        istate[KEY_N] = n
        istate[KEY_STICK] = n_stick
        istate[H_AGE] = 0
    else:
        istate[H_AGE] += 1
    W_end0 = np.empty(6)
    if proportional:
        rel = np.empty(6)
        for a in range(3):
            rel[3 + a] = w_o[a] - w_g[a]
        rel[0] = c0[0] + (rel[4] * x[2] - rel[5] * x[1])
        rel[1] = c0[1] + (rel[5] * x[0] - rel[3] * x[2])
        rel[2] = c0[2] + (rel[3] * x[1] - rel[4] * x[0])
        s = dt / (dt * tau_n + dt * dt)
        for a in range(6):
            acc = 0.0
            for b in range(6):
                acc += H[a, b] * rel[b]
            W_end0[a] = W[a] - s * acc
    else:
        kvs = np.zeros(6)
        for i in range(n):
            vn = vrel[i, 0] * Nc[i, 0] + vrel[i, 1] * Nc[i, 1] + vrel[i, 2] * Nc[i, 2]
            kv = np.empty(3)
            for a in range(3):
                kv[a] = vrel[i, a] * ka[i] + ((kn - ka[i]) * vn) * Nc[i, a]
                kvs[a] += kv[a]
            kvs[3] += r[i, 1] * kv[2] - r[i, 2] * kv[1]
            kvs[4] += r[i, 2] * kv[0] - r[i, 0] * kv[2]
            kvs[5] += r[i, 0] * kv[1] - r[i, 1] * kv[0]
        for a in range(6):
            W_end0[a] = W[a] - dt * kvs[a]
    rhs = W_end0.copy()
    if has_ext:
        for a in range(3):
            rhs[a] += _vR(ext, Rg, a)
            rhs[3 + a] += ext[3] * Rg[0, a] + ext[4] * Rg[1, a] + ext[5] * Rg[2, a]
    W_end = _implicit_solve(A_inv, H, W_end0, rhs, dt, last_dV)
    F1_end = np.empty(3)
    for a in range(3):
        F1_end[a] = F1[a] + 0.5 * (W_end[a] - W[a])
    return W_end, F1_end


@njit(cache=True)
def per_point_forces(dV, pts, dt, kn, cn, mu):
    """The linearised end-of-step force of each contact point on the object (n x 3, G frame), from
    :func:`full_step`'s per-point rows and the object's velocity change over the step."""
    n = pts.shape[0]
    Nc, fn, ft, r, vrel, ka, ca = (
        pts[:, 0:3],
        pts[:, 3],
        pts[:, 4:7],
        pts[:, 7:10],
        pts[:, 10:13],
        pts[:, 13],
        pts[:, 14],
    )
    out = np.empty((n, 3))
    for i in range(n):
        dv0 = dV[0] + (dV[4] * r[i, 2] - dV[5] * r[i, 1])
        dv1 = dV[1] + (dV[5] * r[i, 0] - dV[3] * r[i, 2])
        dv2 = dV[2] + (dV[3] * r[i, 1] - dV[4] * r[i, 0])
        n0, n1, n2 = Nc[i, 0], Nc[i, 1], Nc[i, 2]
        du0, du1, du2 = vrel[i, 0] + dv0, vrel[i, 1] + dv1, vrel[i, 2] + dv2
        dun = du0 * n0 + du1 * n1 + du2 * n2
        dvn = dv0 * n0 + dv1 * n1 + dv2 * n2
        fn_new = max(fn[i] - (dt * kn) * dun - cn * dvn, 0.0)
        a = dt * ka[i]
        c = ca[i]
        t0 = ft[i, 0] - (a * (du0 - dun * n0) + c * (dv0 - dvn * n0))
        t1 = ft[i, 1] - (a * (du1 - dun * n1) + c * (dv1 - dvn * n1))
        t2 = ft[i, 2] - (a * (du2 - dun * n2) + c * (dv2 - dvn * n2))
        mag = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        cap = mu * fn_new
        if mag > cap:
            s = cap / max(mag, 1e-300)
            t0, t1, t2 = t0 * s, t1 * s, t2 * s
        out[i, 0] = fn_new * n0 + t0
        out[i, 1] = fn_new * n1 + t1
        out[i, 2] = fn_new * n2 + t2
    return out


@njit(cache=True)
def linear_step(
    Rg, grip_lin_vel, grip_ang_vel, obj_pos, grip_pos, obj_lin_vel, obj_ang_vel, dt, ext, tau_n,
    max_speed, max_rate, H, A_inv, lin,
):  # fmt: skip
    """:meth:`PatchModel.step_linear`'s solve; returns (ok, the wrench on the object and the force
    on each pad, in the world frame).

    ``lin`` holds the last full step's end-of-step force, torque and pad 1's force, and the object's
    predicted velocity and rate, all in the world frame."""
    out = np.empty(12)
    x, dv, w_o, w_gg = _in_gripper(
        Rg, grip_pos, grip_lin_vel, grip_ang_vel, obj_pos, obj_lin_vel, obj_ang_vel
    )
    _sub_cross(dv, w_gg, x)
    dw = w_o - w_gg
    if (
        dv[0] ** 2 + dv[1] ** 2 + dv[2] ** 2 > max_speed**2
        or dw[0] ** 2 + dw[1] ** 2 + dw[2] ** 2 > max_rate**2
    ):
        return False, out
    e = np.empty(6)
    Wn = np.empty(6)
    for j in range(3):
        e[j] = sum_col(obj_lin_vel, lin, 9, Rg, j)
        e[3 + j] = sum_col(obj_ang_vel, lin, 12, Rg, j)
        Wn[j] = _vR(lin, Rg, j)
        Wn[3 + j] = lin[3] * Rg[0, j] + lin[4] * Rg[1, j] + lin[5] * Rg[2, j]
    rel = np.empty(6)
    rel[:3] = dv
    rel[3:] = dw
    s = dt / (dt * tau_n + dt * dt)
    W_end0 = np.empty(6)
    for a in range(6):
        he = 0.0
        hr = 0.0
        for b in range(6):
            he += H[a, b] * e[b]
            hr += H[a, b] * rel[b]
        W_end0[a] = (Wn[a] - he / dt) - s * hr
    rhs = np.empty(6)
    for a in range(3):
        rhs[a] = W_end0[a] + (_vR(ext, Rg, a))
        rhs[3 + a] = W_end0[3 + a] + (ext[3] * Rg[0, a] + ext[4] * Rg[1, a] + ext[5] * Rg[2, a])
    W_end = _implicit_solve(A_inv, H, W_end0, rhs, dt, np.empty(6))
    for j in range(3):
        F_end = Rg[j, 0] * W_end[0] + Rg[j, 1] * W_end[1] + Rg[j, 2] * W_end[2]
        F1 = lin[6 + j] + 0.5 * (F_end - lin[j])
        out[j] = F_end
        out[3 + j] = Rg[j, 0] * W_end[3] + Rg[j, 1] * W_end[4] + Rg[j, 2] * W_end[5]
        out[6 + j] = F1 - F_end
        out[9 + j] = -F1
    return True, out


@njit(cache=True, inline="always")
def sum_col(v, lin, at, Rg, j):
    """Component j of (v - lin[at:at + 3]) @ Rg."""
    return (v[0] - lin[at]) * Rg[0, j] + (v[1] - lin[at + 1]) * Rg[1, j] + (v[2] - lin[at + 2]) * Rg[2, j]


@njit(cache=True)
def sensor_normals(N_g, pad_rot_g):
    """The elastomer's surface normals of both pads out of contact (the dome's), 2 x N x 3 in the
    sensor frames: the base :func:`sensor_arrays` starts from."""
    n2 = N_g.shape[0]
    n = n2 // 2
    normals = np.empty((2, n, 3))
    for k in range(n2):
        R = pad_rot_g[k // n]
        m0, m1, m2 = N_g[k, 0], N_g[k, 1], N_g[k, 2]
        for b in range(3):
            normals[k // n, k % n, b] = m0 * R[0, b] + m1 * R[1, b] + m2 * R[2, b]
    return normals


@njit(cache=True)
def sensor_arrays(idx, f_on_object, Nc, normals0, pad_rot_g, kn_pad, kt_pad):
    """:meth:`PatchModel.sensor_arrays` for both pads: (force on the sensor in N, elastomer
    displacement in mm, surface normals), each 2 x N x 3 in the sensor frames; ``normals0`` are the
    normals out of contact (:func:`sensor_normals`)."""
    n = normals0.shape[1]
    force = np.zeros((2, n, 3))
    disp = np.zeros((2, n, 3))
    normals = normals0.copy()
    for i in range(idx.shape[0]):
        k = idx[i]
        p, j = k // n, k % n
        R = pad_rot_g[p]
        n0, n1, n2_ = Nc[i, 0], Nc[i, 1], Nc[i, 2]
        f0, f1, f2 = -f_on_object[i, 0], -f_on_object[i, 1], -f_on_object[i, 2]
        fnn = f0 * n0 + f1 * n1 + f2 * n2_  # negative: pressed
        t0, t1, t2 = f0 - fnn * n0, f1 - fnn * n1, f2 - fnn * n2_
        # the elastomer is pushed in by the pad's share of the normal compliance and dragged by shear
        s = fnn / kn_pad
        d0, d1, d2 = s * n0 + t0 / kt_pad, s * n1 + t1 / kt_pad, s * n2_ + t2 / kt_pad
        for b in range(3):
            force[p, j, b] = f0 * R[0, b] + f1 * R[1, b] + f2 * R[2, b]
            disp[p, j, b] = (d0 * R[0, b] + d1 * R[1, b] + d2 * R[2, b]) * 1e3
            normals[p, j, b] = n0 * R[0, b] + n1 * R[1, b] + n2_ * R[2, b]
    return force, disp, normals


@njit(cache=True)
def pad_truth(force_on_object, normals, stick, k1):
    """Per pad of a step's contact points (the left pad's ``k1`` come first), as rows of a 4 x 2
    array: F_n = sum f_n,i; F_t = sum |f_t,i|; the fraction of its points that stick (1 without
    points); the share of sum |f_n,i| on the slipping points (0 without load). The noise-free
    truth of :meth:`PatchModel.pad_normal_tangential_n`, ``stick_fraction`` and
    ``slip_load_fraction`` in one pass."""
    out = np.zeros((4, 2))
    count = np.zeros(2)
    stuck = np.zeros(2)
    load = np.zeros(2)
    slip_load = np.zeros(2)
    for i in range(force_on_object.shape[0]):
        p = 0 if i < k1 else 1
        f0, f1, f2 = force_on_object[i, 0], force_on_object[i, 1], force_on_object[i, 2]
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        fn = f0 * n0 + f1 * n1 + f2 * n2
        t0, t1, t2 = f0 - fn * n0, f1 - fn * n1, f2 - fn * n2
        out[0, p] += fn
        out[1, p] += math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        count[p] += 1.0
        load[p] += abs(fn)
        if stick[i]:
            stuck[p] += 1.0
        else:
            slip_load[p] += abs(fn)
    for p in range(2):
        out[2, p] = stuck[p] / count[p] if count[p] > 0.0 else 1.0
        out[3, p] = slip_load[p] / load[p] if load[p] > 0.0 else 0.0
    return out


@njit(cache=True)
def measured_frames(
    idx, stick, f_on_object, Nc, normals0, pad_rot_g, kn_pad, kt_pad, z, sigma_f, sigma_d, ref_mm
):
    """Both pads' frames as the sensors report them (:meth:`PatchModel.measured_arrays`): the
    noise-free arrays of :func:`sensor_arrays`, Gaussian noise of ``sigma_f`` on the forces and of
    ``sigma_d`` on the displacements from the standard normals ``z`` (per pad, its force's n x 3 when
    ``sigma_f`` > 0, then its displacement's when ``sigma_d`` > 0), the marker positions ``ref_mm`` +
    displacement, and the resultant force and moment (:func:`resultants`). Each noisy value is
    ``x + (0 + sigma z)``, as ``x + Generator.normal(0, sigma)``. Returns (force, displacement,
    normals, positions), each 2 x N x 3, the resultant force and moment, each 2 x 1 x 3, and over
    both pads the measured sums of the points that slip (``stick`` False), (sum |f_t,i|, sum |f_n,i|),
    with |f_t,i| de-biased in the square for 2-D noise of ``sigma_f`` as the numpy path does it."""
    force, disp, normals = sensor_arrays(idx, f_on_object, Nc, normals0, pad_rot_g, kn_pad, kt_pad)
    n = normals0.shape[1]
    pos = np.empty((2, n, 3))
    rf = np.empty((2, 1, 3))
    rm = np.empty((2, 1, 3))
    m = z.shape[0] // 2
    zd = 3 * n if sigma_f > 0.0 else 0
    for p in range(2):
        z0 = p * m
        for i in range(n):
            for b in range(3):
                if sigma_f > 0.0:
                    force[p, i, b] = force[p, i, b] + (0.0 + sigma_f * z[z0 + 3 * i + b])
                if sigma_d > 0.0:
                    disp[p, i, b] = disp[p, i, b] + (0.0 + sigma_d * z[z0 + zd + 3 * i + b])
                pos[p, i, b] = ref_mm[i, b] + disp[p, i, b]
        f1, m1 = resultants(pos[p], force[p])
        rf[p] = f1
        rm[p] = m1
    slip = np.zeros(2)
    for p in range(2):  # per pad, in index order, as the numpy path sums over each pad's mask
        st = 0.0
        sn = 0.0
        for j in range(idx.shape[0]):
            k = idx[j]
            if k // n != p or stick[j]:
                continue
            i = k % n
            f0, f1_, f2 = force[p, i, 0], force[p, i, 1], force[p, i, 2]
            n0, n1, n2 = normals[p, i, 0], normals[p, i, 1], normals[p, i, 2]
            fn = f0 * n0 + f1_ * n1 + f2 * n2
            t0, t1, t2 = f0 - fn * n0, f1_ - fn * n1, f2 - fn * n2
            st += math.sqrt(max(t0 * t0 + t1 * t1 + t2 * t2 - 2.0 * sigma_f * sigma_f, 0.0))
            sn += abs(fn)
        slip[0] += st
        slip[1] += sn
    return force, disp, normals, pos, rf, rm, slip


@njit(cache=True)
def resultants(positions, force):
    """A frame's ``3D_ResultantForce`` (sum_i f_i) and ``3D_ResultantMoment`` (sum_i r_i x f_i), each
    1 x 3, in one pass over its points."""
    f = np.zeros((1, 3))
    m = np.zeros((1, 3))
    for i in range(force.shape[0]):
        r0, r1, r2 = positions[i, 0], positions[i, 1], positions[i, 2]
        f0, f1, f2 = force[i, 0], force[i, 1], force[i, 2]
        f[0, 0] += f0
        f[0, 1] += f1
        f[0, 2] += f2
        m[0, 0] += r1 * f2 - r2 * f1
        m[0, 1] += r2 * f0 - r0 * f2
        m[0, 2] += r0 * f1 - r1 * f0
    return f, m
