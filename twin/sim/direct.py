"""The twin's physics steps between two frames in one compiled call, through PyBullet's C API.

A twin step through pybullet's Python functions makes six calls (the object's state twice, the
table contacts, the force, the torque, the step), each parsing its arguments and building tuples,
and some fifty Python operations around them and the patch kernel. Run from compiled code, the same
C functions and the same arithmetic take a fraction of that. pybullet exports its C API (the
``b3...`` functions of examples/SharedMemory/PhysicsClientC_API.h in its sources), and
:func:`run_steps` calls them by address from a numba kernel. The results are the Python path's
bit for bit (tests/test_sim_direct.py runs both).

The client handle of a connection made from Python is in pybullet's static table
``sPhysicsClients1``, which the module does not export. :func:`client_handle` finds the table's
address from the extension's ELF symbol table (Linux wheels keep their local symbols), reads the
connection's entry and checks it against the Python API (the same body count and an object's
position), for the pybullet API version whose headers the layouts here come from. Elsewhere, or if
a check fails, it returns None and the twin steps through the Python API.

The steps run here are those in which only the object and the fingers move: the TCP at rest or in a
moveL that only translates, the friction and mass constant, and the grasp in a state the steps leave
alone (held off the table, free of the pads, or gripped on the table before the lift). The kernel
stops at the next frame, at a step that may change the grasp's state (which Python then applies),
or after ``max_steps``. docs/patch_model.md ("The compiled steps between frames") has the rest.
"""

from __future__ import annotations

import ctypes
import math
import platform
import struct
import sys

import numpy as np
import pybullet as pb
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from twin.sim import patch_kernel as pk
from twin.sim.kinematics import GripperServo, profile_at

__all__ = ["c_api", "client_handle", "run_steps"]

# the statuses the kernel checks (EnumSharedMemoryServerStatus in examples/SharedMemory/
# SharedMemoryPublic.h of pybullet 3.2; client_handle checks the first against a request)
CMD_ACTUAL_STATE_UPDATE_COMPLETED = 21
CMD_STEP_FORWARD_SIMULATION_COMPLETED = 26
CMD_CONTACT_POINT_INFORMATION_COMPLETED = 39
EF_WORLD_FRAME = 2
_FUNCTIONS = (
    "b3InitStepSimulationCommand",
    "b3SubmitClientCommandAndWaitStatus",
    "b3GetStatusType",
    "b3RequestActualStateCommandInit",
    "b3GetStatusActualState",
    "b3ApplyExternalForceCommandInit",
    "b3ApplyExternalForce",
    "b3ApplyExternalTorque",
    "b3InitRequestContactPointInformation",
    "b3SetContactFilterBodyA",
    "b3SetContactFilterBodyB",
    "b3GetContactPointInformation",
    "b3GetNumBodies",
)
# positions of the functions in the address array of c_api, which run_steps takes
(_STEP_INIT, _SUBMIT, _STATUS_TYPE, _STATE_INIT, _GET_STATE, _FORCE_INIT, _APPLY_FORCE, _APPLY_TORQUE,
 _CONTACT_INIT, _FILTER_A, _FILTER_B, _CONTACT_INFO, _NUM_BODIES) = range(len(_FUNCTIONS))  # fmt: skip
#: b3ContactPointData (SharedMemoryPublic.h): five ints, then doubles from byte 24; 176 bytes
CONTACT_SIZE = 176
_NORMAL_ON_B, _NORMAL_FORCE, _FRICTION_1, _FRICTION_2, _DIRECTION_1, _DIRECTION_2 = (
    72,
    104,
    112,
    120,
    128,
    152,
)
# error codes of run_steps
OK, ERR_STATE, ERR_CONTACTS, ERR_STEP = 0, 1, 2, 3


def _elf_symbols(path: str, names: set[bytes]) -> dict[bytes, int]:
    """The values (addresses relative to the load base) of the named symbols in an ELF64
    little-endian file's symbol table; empty if the file is not one or has no such table."""
    with open(path, "rb") as f:
        head = f.read(64)
        if len(head) < 64 or head[:4] != b"\x7fELF" or head[4] != 2 or head[5] != 1:
            return {}
        e_shoff, = struct.unpack_from("<Q", head, 40)  # fmt: skip
        e_shentsize, e_shnum = struct.unpack_from("<HH", head, 58)
        if e_shentsize != 64 or not 0 < e_shnum < 10_000:
            return {}
        f.seek(e_shoff)
        sections = np.frombuffer(
            f.read(64 * e_shnum),
            dtype=np.dtype(
                [
                    ("name", "<u4"),
                    ("type", "<u4"),
                    ("flags", "<u8"),
                    ("addr", "<u8"),
                    ("offset", "<u8"),
                    ("size", "<u8"),
                    ("link", "<u4"),
                    ("info", "<u4"),
                    ("align", "<u8"),
                    ("entsize", "<u8"),
                ]
            ),
        )
        symtab = [s for s in sections if s["type"] == 2]  # SHT_SYMTAB
        if not symtab or symtab[0]["link"] >= e_shnum:
            return {}
        sym, strs = symtab[0], sections[symtab[0]["link"]]
        f.seek(int(strs["offset"]))
        strtab = f.read(int(strs["size"]))
        f.seek(int(sym["offset"]))
        table = np.frombuffer(
            f.read(int(sym["size"])),
            dtype=np.dtype(
                [
                    ("name", "<u4"),
                    ("info", "u1"),
                    ("other", "u1"),
                    ("shndx", "<u2"),
                    ("value", "<u8"),
                    ("size", "<u8"),
                ]
            ),
        )
    found = {}
    for name in names:
        at = strtab.find(b"\x00" + name + b"\x00")
        if at >= 0:
            hit = np.flatnonzero(table["name"] == at + 1)
            if len(hit):
                found[name] = int(table["value"][hit[0]])
    return found


#: pybullet.getAPIVersion() of the headers the layouts and status values here are read from
API_VERSION = 202010061
MAX_PHYSICS_CLIENTS = 1024  # pybullet.c
_API: np.ndarray | None = None  # c_api's answer in this process, once found
_LOOKED = False  # whether _locate has looked (its answer does not change within a process)
_TABLE: int | None = None  # address of sPhysicsClients1 in this process


def _locate() -> None:
    """Find the client table and the C API's addresses (into _TABLE and _API), once."""
    global _API, _LOOKED, _TABLE
    if _LOOKED:
        return
    _LOOKED = True
    if not sys.platform.startswith("linux") or platform.machine() not in ("x86_64", "aarch64"):
        return  # the int64-for-int calls below rely on these ABIs
    names = (b"sPhysicsClients1", b"b3InitStepSimulationCommand", b"b3GetNumBodies")
    try:
        lib = ctypes.CDLL(pb.__file__)
        syms = _elf_symbols(pb.__file__, set(names))
    except OSError:
        return
    if len(syms) != len(names):
        return
    step, count = (ctypes.cast(getattr(lib, n.decode()), ctypes.c_void_p).value for n in names[1:])
    if step is None or count is None:
        return
    base = step - syms[names[1]]
    if count - base != syms[names[2]]:  # the file's symbols are not those of the loaded module
        return
    addr = [ctypes.cast(getattr(lib, n), ctypes.c_void_p).value for n in _FUNCTIONS]
    if all(addr):
        _API = np.array(addr, dtype=np.int64)
        _TABLE = base + syms[names[0]]


def c_api() -> np.ndarray | None:
    """The C API's function addresses (int64, in :data:`_FUNCTIONS`'s order), or None where
    :func:`client_handle` cannot work."""
    _locate()
    return _API


def client_handle(physics_client_id: int, body: int) -> int | None:
    """The C API handle of a pybullet connection made from Python, checked: None if it cannot be
    found (not Linux, no symbol table, another pybullet API version) or does not answer as the
    Python API does (the body count, and ``body``'s position through a state request)."""
    _locate()
    table, api = _TABLE, _API
    if table is None or api is None or not 0 <= physics_client_id < MAX_PHYSICS_CLIENTS:
        return None
    if pb.getAPIVersion(physicsClientId=physics_client_id) != API_VERSION:
        return None
    handle = ctypes.c_void_p.from_address(table + 8 * physics_client_id).value
    if not handle:
        return None
    vp, i = ctypes.c_void_p, ctypes.c_int
    num_bodies = ctypes.CFUNCTYPE(i, vp)(int(api[_NUM_BODIES]))
    if num_bodies(handle) != pb.getNumBodies(physicsClientId=physics_client_id):
        return None
    state_init = ctypes.CFUNCTYPE(vp, vp, i)(int(api[_STATE_INIT]))
    submit = ctypes.CFUNCTYPE(vp, vp, vp)(int(api[_SUBMIT]))
    status_type = ctypes.CFUNCTYPE(i, vp)(int(api[_STATUS_TYPE]))
    get_state = ctypes.CFUNCTYPE(i, vp, vp, vp, vp, vp, vp, vp, vp)(int(api[_GET_STATE]))
    status = submit(handle, state_init(handle, body))
    if status_type(status) != CMD_ACTUAL_STATE_UPDATE_COMPLETED:
        return None
    q = ctypes.POINTER(ctypes.c_double)()
    get_state(status, None, None, None, None, ctypes.addressof(q), None, None)
    pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=physics_client_id)
    if not q or tuple(q[j] for j in range(3)) != tuple(pos):
        return None
    return int(handle)


# -- calling C from numba -------------------------------------------------------------------------
def _c_call(ret: str):
    """An intrinsic ``call(address, args)`` calling the C function at ``address`` with the int64
    tuple ``args`` (handles, pointers and ints: on x86-64 and aarch64 each travels in a 64-bit
    register, of which an int parameter reads the low half) and returning an int64 (``"i64"``), an int
    (``"i32"``) or nothing (``"void"``)."""

    @intrinsic
    def call(typingctx, address, args):
        if not isinstance(args, types.UniTuple) or args.dtype != types.int64:
            return None
        n = args.count
        res = {"i64": types.int64, "i32": types.int32, "void": types.none}[ret]
        sig = res(types.int64, args)

        def codegen(context, builder, signature, llargs):
            i64 = ir.IntType(64)
            rty = {"i64": i64, "i32": ir.IntType(32), "void": ir.VoidType()}[ret]
            fnty = ir.FunctionType(rty, [i64] * n)
            fn = builder.inttoptr(llargs[0], fnty.as_pointer())
            out = builder.call(fn, [builder.extract_value(llargs[1], i) for i in range(n)])
            return context.get_dummy_value() if ret == "void" else out

        return sig, codegen

    return call


_call_p = _c_call("i64")
_call_i = _c_call("i32")
_call_v = _c_call("void")


@intrinsic
def _load_f64(typingctx, address):
    """The double at ``address``."""

    def codegen(context, builder, signature, llargs):
        return builder.load(builder.inttoptr(llargs[0], ir.DoubleType().as_pointer()))

    return types.float64(types.int64), codegen


@intrinsic
def _load_i64(typingctx, address):
    """The 64-bit integer (a pointer) at ``address``."""

    def codegen(context, builder, signature, llargs):
        return builder.load(builder.inttoptr(llargs[0], ir.IntType(64).as_pointer()))

    return types.int64(types.int64), codegen


@intrinsic
def _load_i32(typingctx, address):
    """The int at ``address``."""

    def codegen(context, builder, signature, llargs):
        return builder.load(builder.inttoptr(llargs[0], ir.IntType(32).as_pointer()))

    return types.int32(types.int64), codegen


# -- the steps ------------------------------------------------------------------------------------
#: the grasp's states run_steps continues in (see SimBackend._direct_grasp)
FREE, HELD, GRIPPED = 0, 1, 2
# the gripper servo's state as run_steps reads and advances it (GripperServo.state)
S_WIDTH, S_TARGET, S_SPEED, S_FORCE, S_VELOCITY, S_OBJ, S_SETTLED, S_ACTIVE = (
    GripperServo.STATE_FIELDS.index(f)
    for f in (
        "width_mm",
        "target_mm",
        "speed_mm_s",
        "force_limit_n",
        "velocity_mm_s",
        "obj",
        "settled",
        "active",
    )
)


_profile_at = njit(cache=True, inline="always")(profile_at)


@njit(cache=True)
def _tcp_update(m, pos, lin_vel, ang_vel, lin_acc, dt):
    """TcpTrajectory.update on a motion array (TcpTrajectory.motion) that is not at rest: a moveL
    that only translates (TcpTrajectory._update_move), or the step after it that clears the
    acceleration."""
    if m[0] == 2.0:
        for j in range(3):
            lin_acc[j] = 0.0
        m[0] = 0.0
        return
    t = m[1] + dt
    m[1] = t
    L = m[8]
    s, sd = _profile_at(t, m[2], m[3], m[4], m[5], m[6], m[7], L)
    frac = s / L
    k = frac * L if m[9] != 0.0 else 0.0
    arrived = s >= L
    for j in range(3):
        v_old = lin_vel[j]
        pos[j] = m[10 + j] + m[13 + j] * k
        lin_vel[j] = 0.0 if arrived else m[13 + j] * sd
        ang_vel[j] = 0.0 if arrived else m[16 + j] * (sd / L)
        lin_acc[j] = (lin_vel[j] - v_old) / dt
    if arrived:
        m[0] = 2.0


@njit(cache=True)
def _servo_update(servo, dt, grip_force_n):
    """GripperServo.update on the state array ``servo``."""
    err = servo[S_TARGET] - servo[S_WIDTH]
    if abs(err) < 1e-9:
        servo[S_VELOCITY] = 0.0
        servo[S_OBJ] = 3.0
        servo[S_SETTLED] = 1.0
        return
    if err < 0.0 and grip_force_n >= servo[S_FORCE]:
        back = 0.0
        if grip_force_n > 1.02 * servo[S_FORCE]:
            back = min(servo[S_SPEED] * dt, 0.02)
        servo[S_WIDTH] += back
        servo[S_VELOCITY] = back / dt
        servo[S_OBJ] = 2.0
        return
    step = math.copysign(min(abs(err), servo[S_SPEED] * dt), err)
    servo[S_WIDTH] += step
    servo[S_VELOCITY] = step / dt
    servo[S_OBJ] = 3.0 if abs(servo[S_TARGET] - servo[S_WIDTH]) < 1e-9 else 0.0


@njit(cache=True, inline="always")
def _submit(api, h, cmd):
    return _call_p(api[_SUBMIT], (h, cmd))


@njit(cache=True, inline="always")
def _ptr(a):
    return np.int64(a.ctypes.data)


@njit(cache=True)
def run_steps(
    api, h, body, table, max_steps, step_count, next_frame_step, multirate, grasp, lin_ok, has_last,
    last_n, last_first, last_end, radius, mass, gravity, Rg, motion, grip_pos, grip_lin_vel, grip_ang_vel,
    grip_acc, servo, mu, dt, inertia_diag, base_g, sign, N_g, n_per_pad, shape, shape_p, margin, slip_tie, kn,
    cn, kt, ct, tau_n, proportional, P, fstate, istate, cand, N_cand, in_contact, anchors, H, A_inv,
    last_dV, lin, max_speed, max_rate,
):  # fmt: skip
    """Up to ``max_steps`` twin steps (SimBackend._physics_step with the TCP at rest or in a moveL that
    only translates, the friction and mass constant and implicit patch steps), until the step that
    reaches ``next_frame_step`` or that may change the grasp's state (SimBackend._update_grasp_state)
    from ``grasp``: HELD (both pads carry the object off the table), FREE (not gripped by both pads,
    not held since the last grasp) or GRIPPED (both pads on it, on the table, not yet lifted).

    ``servo`` is the gripper's state (GripperServo.state), ``motion`` the TCP's (TcpTrajectory.motion)
    with its position, velocities and acceleration: all advanced in place as their update methods do.

    ``api`` are the :func:`c_api` addresses, ``h`` the client handle, ``body`` and ``table`` the
    object's and the table's ids. ``lin_ok`` (PatchModel.linear_ok), ``has_last``, ``last_n`` and the
    first and last contact indices describe the patch's last step; the patch's arrays
    (PatchModel.kernel_args) are updated in place.
    Returns (error code, steps done, kind of the last step (1 full, 2 linear, 0 none), whether the
    grasp's state changed at the last step, whether the object touched the table at it, the grip
    force then, the patch's lin_ok, the last step's wrench and pad forces (12), and the last full
    step's contact indices, stick flags, per-point rows, wrench and pad forces, and velocity change;
    its indices are empty if the loop made no full step with contact)."""
    qbuf = np.zeros(2, dtype=np.int64)  # const double* actualStateQ, actualStateQdot
    info = np.zeros(2, dtype=np.int64)  # struct b3ContactInformation
    pos = np.empty(3)
    lin_v = np.empty(3)
    ang_v = np.empty(3)
    rot = np.empty((3, 3))
    ext = np.zeros(6)
    f3 = np.empty(3)
    t3 = np.empty(3)
    out = np.zeros(12)
    full_idx = np.empty(0, dtype=np.intp)
    full_stick = np.empty(0, dtype=np.bool_)
    full_pts = np.empty((0, 15))
    full_dV = np.zeros(6)
    full_out = np.zeros(12)
    kind = 0
    changed = False
    on_table = False
    grip = 0.0
    done = 0
    err = OK
    world_frame = np.int64(EF_WORLD_FRAME)
    while done < max_steps:
        # the object's state: one request gives positions and velocities
        st = _submit(api, h, _call_p(api[_STATE_INIT], (h, np.int64(body))))
        if _call_i(api[_STATUS_TYPE], (st,)) != CMD_ACTUAL_STATE_UPDATE_COMPLETED:
            err = ERR_STATE
            break
        _call_i(api[_GET_STATE], (st, np.int64(0), np.int64(0), np.int64(0), np.int64(0), _ptr(qbuf),
                         _ptr(qbuf) + 8, np.int64(0)))  # fmt: skip
        q, qd = qbuf[0], qbuf[1]
        for j in range(3):
            pos[j] = _load_f64(q + 8 * j)
            lin_v[j] = _load_f64(qd + 8 * j)
            ang_v[j] = _load_f64(qd + 24 + 8 * j)
        # the rotation as pybullet.getMatrixFromQuaternion computes it (btMatrix3x3::setRotation)
        x, y, z, w = _load_f64(q + 24), _load_f64(q + 32), _load_f64(q + 40), _load_f64(q + 48)
        d = x * x + y * y + z * z + w * w
        s = 2.0 / d
        xs, ys, zs = x * s, y * s, z * s
        wx, wy, wz = w * xs, w * ys, w * zs
        xx, xy, xz = x * xs, x * ys, x * zs
        yy, yz, zz = y * ys, y * zs, z * zs
        rot[0, 0], rot[0, 1], rot[0, 2] = 1.0 - (yy + zz), xy - wz, xz + wy
        rot[1, 0], rot[1, 1], rot[1, 2] = xy + wz, 1.0 - (xx + zz), yz - wx
        rot[2, 0], rot[2, 1], rot[2, 2] = xz - wy, yz + wx, 1.0 - (xx + yy)
        # the table's reaction at the last step, as SimWorld.table_force
        fx = fy = fz = 0.0
        on_table = False
        if pos[2] - radius < 0.01:
            cmd = _call_p(api[_CONTACT_INIT], (h,))
            _call_v(api[_FILTER_A], (cmd, np.int64(body)))
            _call_v(api[_FILTER_B], (cmd, np.int64(table)))
            st = _submit(api, h, cmd)
            if _call_i(api[_STATUS_TYPE], (st,)) != CMD_CONTACT_POINT_INFORMATION_COMPLETED:
                err = ERR_CONTACTS
                break
            _call_v(api[_CONTACT_INFO], (h, _ptr(info)))
            n_cp = _load_i32(_ptr(info))
            cps = info[1]
            for c in range(n_cp):
                a = cps + CONTACT_SIZE * c
                fn, f1, f2 = (
                    _load_f64(a + _NORMAL_FORCE),
                    _load_f64(a + _FRICTION_1),
                    _load_f64(a + _FRICTION_2),
                )
                nx, ny, nz = (
                    _load_f64(a + _NORMAL_ON_B),
                    _load_f64(a + _NORMAL_ON_B + 8),
                    _load_f64(a + _NORMAL_ON_B + 16),
                )
                ax, ay, az = (
                    _load_f64(a + _DIRECTION_1),
                    _load_f64(a + _DIRECTION_1 + 8),
                    _load_f64(a + _DIRECTION_1 + 16),
                )
                bx, by, bz = (
                    _load_f64(a + _DIRECTION_2),
                    _load_f64(a + _DIRECTION_2 + 8),
                    _load_f64(a + _DIRECTION_2 + 16),
                )
                fx += fn * nx - f1 * ax - f2 * bx
                fy += fn * ny - f1 * ay - f2 * by
                fz += fn * nz - f1 * az - f2 * bz
            on_table = n_cp > 0
        ext[0], ext[1], ext[2] = fx, fy, fz - mass * gravity
        # the patch: PatchModel.advance
        half_width = servo[S_WIDTH] * 5e-4
        finger_speed = servo[S_VELOCITY]
        stepped = False
        linear = multirate and finger_speed == 0.0 and step_count + 1 < next_frame_step
        if linear and lin_ok and istate[pk.HAVE_H] != 0:
            if has_last and last_n > 0:
                ok, lout = pk.linear_step(
                    Rg, grip_lin_vel, grip_ang_vel, pos, grip_pos, lin_v, ang_v, dt, ext, tau_n, max_speed,
                    max_rate, H, A_inv, lin,
                )  # fmt: skip
                if ok:
                    lin_ok = False
                    out = lout
                    kind = 2
                    stepped = True
        if not stepped:
            idx, stick, pts, fout = pk.full_step(
                Rg, grip_pos, grip_lin_vel, grip_ang_vel, half_width, finger_speed * 5e-4, pos, rot, lin_v,
                ang_v, mu, dt, mass, inertia_diag, ext, True, True, base_g, sign, N_g, n_per_pad, shape,
                shape_p, margin, slip_tie, kn, cn, kt, ct, tau_n, proportional, P, fstate, istate, cand,
                N_cand, in_contact, anchors, H, A_inv, last_dV, lin,
            )  # fmt: skip
            out = fout
            kind = 1
            full_idx, full_stick, full_pts, full_out = idx, stick, pts, fout
            full_dV[:] = last_dV
            has_last = True
            last_n = idx.shape[0]
            if last_n > 0:
                last_first, last_end = idx[0], idx[last_n - 1]
                lin_ok = proportional
        if last_n > 0:
            for j in range(3):
                f3[j] = out[j]
                t3[j] = out[3 + j]
            cmd = _call_p(api[_FORCE_INIT], (h,))
            args = (cmd, np.int64(body), np.int64(-1), _ptr(f3), _ptr(pos), world_frame)
            _call_v(api[_APPLY_FORCE], args)
            _submit(api, h, cmd)
            cmd = _call_p(api[_FORCE_INIT], (h,))
            _call_v(api[_APPLY_TORQUE], (cmd, np.int64(body), np.int64(-1), _ptr(t3), world_frame))
            _submit(api, h, cmd)
            # grip force: the pads' normal reaction along the closing axis
            grip = 0.5 * (
                (out[6] - out[9]) * Rg[0, 1] + (out[7] - out[10]) * Rg[1, 1] + (out[8] - out[11]) * Rg[2, 1]
            )
        else:
            grip = 0.0
        st = _submit(api, h, _call_p(api[_STEP_INIT], (h,)))
        if _call_i(api[_STATUS_TYPE], (st,)) != CMD_STEP_FORWARD_SIMULATION_COMPLETED:
            err = ERR_STEP
            break
        if motion[0] != 0.0:
            _tcp_update(motion, grip_pos, grip_lin_vel, grip_ang_vel, grip_acc, dt)
        if servo[S_ACTIVE] != 0.0 and servo[S_SETTLED] == 0.0:
            _servo_update(servo, dt, grip)
        step_count += 1
        done += 1
        # the grasp's state (SimBackend._update_grasp_state): unchanged, or Python applies it
        both = last_n > 0 and last_first < n_per_pad <= last_end
        if grasp == HELD:
            changed = not (both and not on_table)
        elif grasp == FREE:
            changed = both
        else:
            changed = last_n == 0 or (both and not on_table)
        if changed or step_count >= next_frame_step:
            break
    return (
        err,
        done,
        kind,
        changed,
        on_table,
        grip,
        lin_ok,
        out,
        full_idx,
        full_stick,
        full_pts,
        full_out,
        full_dV,
    )
