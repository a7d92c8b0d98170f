"""The seven-phase machine and the control law on scripted inputs."""

from __future__ import annotations

import numpy as np
import pytest
from frames import hertz_loads, press, uniform_grip

from controllers import (
    ConfigError,
    FilterConfig,
    GraspConfig,
    GraspController,
    PaperObservationModel,
    ParticleFilter,
    Phase,
    PhaseError,
    grasp_contact,
)
from controllers import robotiq_units as ru

MU = 0.5


def grip(fn: float, ft: float = 0.0):
    return grasp_contact([uniform_grip(fn, ft), uniform_grip(fn, ft)])


def test_robotiq_mapping_follows_the_driver_formula():
    assert ru.position_to_width_mm(230) == pytest.approx(0.0)
    assert ru.position_to_width_mm(3) == pytest.approx(85.0)
    assert ru.position_to_width_mm(0) == pytest.approx(85.0)  # clamped
    assert ru.width_mm_to_position(85.0) == 3
    assert ru.width_mm_to_position(0.0) == 230
    for n in range(3, 231):
        assert ru.width_mm_to_position(ru.position_to_width_mm(n)) == n
    assert ru.MM_PER_COUNT == pytest.approx(0.374, abs=1e-3)
    assert ru.speed_to_register(20) == 0 and ru.speed_to_register(150) == 255
    assert ru.force_to_register(20) == 0 and ru.force_to_register(235) == 255
    assert ru.force_from_register(ru.force_to_register(100.0)) == pytest.approx(100.0, abs=0.5)
    assert ru.speed_to_register(1000) == 255 and ru.force_to_register(0) == 0


def test_reach_closes_by_a_step_per_tick_until_the_threshold():
    cfg = GraspConfig(contact_threshold_n=0.5, reach_step_mm=0.5)
    c = GraspController(cfg)
    c.start(60.0)
    widths = []
    for _ in range(4):
        out = c.step(grip(0.0), MU, 60.0)
        assert out.phase is Phase.REACH
        widths.append(out.command.width_mm)
    np.testing.assert_allclose(widths, [59.5, 59.0, 58.5, 58.0])
    out = c.step(grip(0.4), MU, 58.0)  # below the threshold: keep closing
    assert out.phase is Phase.REACH and out.dx_mm == pytest.approx(0.5)
    out = c.step(grip(0.6), MU, 57.5)
    assert out.phase is Phase.LOAD and "contact" in out.events
    assert out.command.position == ru.width_mm_to_position(out.command.width_mm)


def _in_load(cfg: GraspConfig | None = None) -> GraspController:
    """A controller that has just made contact (load may end on its first regulated tick)."""
    c = GraspController(cfg or GraspConfig(min_load_ticks=1))
    c.start(40.0)
    c.step(grip(1.0, 0.0), MU, 40.0)
    assert c.phase is Phase.LOAD
    return c


def test_proportional_law_outside_the_band_and_hold_inside():
    cfg = GraspConfig(kp_mm=2.0, delta_cf=0.05, cf_target=0.25, max_step_mm=1.0, min_load_ticks=1)
    c = _in_load(cfg)
    w = c.width_cmd_mm
    # F_t / F_n = 1.7 / 4 = 0.425 -> cf = 1 - 0.425 / 0.5 = 0.15: close by 2 * (0.25 - 0.15) = 0.2 mm
    out = c.step(grip(4.0, 1.7), MU, w)
    assert out.cf == pytest.approx(0.15)
    assert out.dx_mm == pytest.approx(0.2)
    assert out.command.width_mm == pytest.approx(w - 0.2)
    # inside the band (cf = 0.28): hold
    w = out.command.width_mm
    out = c.step(grip(4.0, 1.44), MU, w)
    assert out.cf == pytest.approx(0.28)
    assert out.dx_mm == 0.0 and out.command.width_mm == pytest.approx(w)
    # far above target (cf = 0.8): open by 2 * 0.55 = 1.1, bounded to one count's worth
    out = c.step(grip(4.0, 0.4), MU, w)
    assert out.dx_mm == pytest.approx(-cfg.max_open_step_mm)
    assert "step_limited" in out.events


def test_load_ends_in_the_band_and_a_lift_requested_early_waits_for_it():
    c = _in_load()
    c.request(Phase.LIFT)  # sequencer asks early
    out = c.step(grip(4.0, 1.8), MU, c.width_cmd_mm)  # cf 0.1: not yet
    assert out.phase is Phase.LOAD and not out.load_done
    out = c.step(grip(4.0, 1.5), MU, c.width_cmd_mm)  # cf 0.25: in the band
    assert out.load_done and out.phase is Phase.LIFT and "lift" in out.events
    c.request(Phase.HOLD)
    assert c.phase is Phase.HOLD
    c.request(Phase.REPLACE)
    c.request(Phase.UNLOAD)
    assert c.phase is Phase.UNLOAD


def test_load_also_ends_when_the_contact_floor_stops_opening():
    c = _in_load(GraspConfig(contact_threshold_n=0.5, min_load_ticks=1))
    out = c.step(grip(0.45, 0.0), MU, c.width_cmd_mm)  # cf = 1 wants to open, but F_n is at the floor
    assert "contact_floor" in out.events and out.dx_mm == 0.0
    assert out.load_done


def test_force_cap_blocks_closing_and_sets_the_force_register():
    cfg = GraspConfig(force_cap_n=10.0, min_load_ticks=1)
    c = _in_load(cfg)
    out = c.step(grip(10.5, 5.0), MU, c.width_cmd_mm)  # cf 0: would close hard
    assert "force_cap" in out.events and out.dx_mm == 0.0
    assert out.command.force == ru.force_to_register(20.0)  # FOR cannot go below the 20 N minimum
    c2 = _in_load(cfg)
    out = c2.step(grip(10.5, 0.5), MU, c2.width_cmd_mm)  # opening is still allowed at the cap
    assert out.dx_mm < 0
    assert GraspController(GraspConfig(force_cap_n=100.0)).step(grip(0), MU, 50).command.force == (
        ru.force_to_register(100.0)
    )


def test_contact_lost_in_hold_closes_again_and_stale_frames_hold():
    c = _in_load()
    c.step(grip(4.0, 1.5), MU, c.width_cmd_mm)
    c.request(Phase.LIFT)
    c.request(Phase.HOLD)
    w = c.width_cmd_mm
    out = c.step(grip(0.0), MU, w)
    assert "contact_lost" in out.events and out.dx_mm == pytest.approx(c.config.reach_step_mm)
    w = out.command.width_mm
    out = c.step(None, MU, w)
    assert "no_frame_hold" in out.events and out.dx_mm == 0.0 and out.command.width_mm == w


def test_unload_and_release_open_with_bounded_steps():
    cfg = GraspConfig(unload_step_mm=0.5, max_step_mm=1.0, release_width_mm=70.0, min_load_ticks=1)
    c = _in_load(cfg)
    c.step(grip(4.0, 1.5), MU, c.width_cmd_mm)
    for p in (Phase.LIFT, Phase.HOLD, Phase.REPLACE, Phase.UNLOAD):
        c.request(p)
    w = c.width_cmd_mm
    out = c.step(grip(2.0, 0.1), MU, w)
    assert out.phase is Phase.UNLOAD and out.dx_mm == pytest.approx(-0.5)
    out = c.step(grip(0.0), MU, out.command.width_mm)
    assert "unloaded" in out.events
    c.request(Phase.RELEASE)
    width = out.command.width_mm
    for _ in range(200):
        out = c.step(grip(0.0), MU, width)
        assert abs(out.dx_mm) <= 1.0 + 1e-12
        width = out.command.width_mm
    assert width == pytest.approx(70.0)


def test_load_does_not_end_on_the_first_frames_of_a_contact():
    c = GraspController(GraspConfig(min_load_ticks=5))
    c.start(40.0)
    c.request(Phase.LIFT)
    outs = [c.step(grip(4.0, 1.5), MU, 40.0) for _ in range(6)]  # cf = 0.25 from the first touch
    assert [o.load_done for o in outs] == [False] * 4 + [True, True]
    assert outs[4].phase is Phase.LIFT


def test_quantization_memory_stops_a_limit_cycle_between_two_counts():
    """A stiff contact: one register count more is too firm, one less lets the object slide.
    The law alone would cycle; the controller settles on the count that held."""
    cfg = GraspConfig(kp_mm=2.0, min_load_ticks=1)
    c = GraspController(cfg)
    c.start(41.0)
    firm_pos = ru.width_mm_to_position(40.0)

    def plant(width_mm):  # F_n jumps by a whole count's worth: 0.3 N (slides) or 3 N (cf 0.9)
        return grip(3.0, 0.15) if ru.width_mm_to_position(width_mm) >= firm_pos else grip(0.3, 0.15)

    width = 41.0
    positions = []
    for _ in range(120):
        out = c.step(plant(width), MU, width)
        width = out.command.width_mm
        positions.append(out.command.position)
    tail = positions[-60:]
    assert min(tail) >= firm_pos, "opened back into the count where the object slid"
    assert any("quantization_hold" in e for e in [out.events])  # still being held off


def test_command_never_leads_the_measured_width_by_more_than_max_lead():
    cfg = GraspConfig(max_lead_mm=3.0, min_load_ticks=1)
    c = _in_load(cfg)
    measured = c.width_cmd_mm  # the fingers are blocked by a rigid object: width stays put
    for _ in range(50):
        out = c.step(grip(4.0, 3.0), MU, measured)  # cf 0: keeps asking to close
    assert out.command.width_mm == pytest.approx(measured - 3.0)


def test_invalid_requests_name_the_allowed_ones():
    c = GraspController()
    c.start(50.0)
    with pytest.raises(PhaseError, match="allowed: lift, release"):
        c.request(Phase.HOLD)
    c.request(Phase.RELEASE)  # abort is always allowed
    assert c.phase is Phase.RELEASE
    with pytest.raises(PhaseError):
        c.request(Phase.LOAD)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"cf_target": 1.0}, "cf_target"),
        ({"delta_cf": 0.3}, "delta_cf"),
        ({"kp_mm": 0.0}, "kp_mm"),
        ({"reach_step_mm": 2.0}, "reach_step_mm"),
        ({"force_cap_n": 0.1}, "force_cap_n"),
        ({"max_width_mm": 90.0}, "max_width_mm"),
    ],
)
def test_bad_controller_config_names_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        GraspConfig(**kwargs)


class ScriptedGrip:
    """A scripted plant: F_n = k (w0 - width) per pad on a compliant object, F_t = load / 2."""

    def __init__(self, w0: float = 40.0, k_n_per_mm: float = 2.0, weight_n: float = 2.0) -> None:
        self.w0, self.k, self.weight = w0, k_n_per_mm, weight_n

    def contact(self, width: float, load_fraction: float):
        fn = max(0.0, self.k * (self.w0 - width))
        ft = min(load_fraction * self.weight / 2, MU * fn)
        return grip(fn, ft) if fn > 0 else grip(0.0)


def test_closed_loop_on_a_scripted_plant_settles_at_the_target_margin():
    """With the true mu the loop settles where F_n = F_t / (mu (1 - cf_target)) within the band."""
    plant = ScriptedGrip()
    cfg = GraspConfig(contact_threshold_n=0.3, kp_mm=1.0)
    c = GraspController(cfg)
    width = 50.0
    c.start(width)
    c.request(Phase.LIFT)
    phases, events = [], []
    for tick in range(300):
        load = min(1.0, tick / 60)  # the arm lifts: the tangential load ramps up to the weight
        out = c.step(plant.contact(width, load), MU, width)
        width = out.command.width_mm  # an ideal position servo
        phases.append(out.phase)
        events += out.events
        if tick == 200:
            c.request(Phase.HOLD)
    assert "contact" in events and "load_done" in events and "lift" in events
    assert phases[0] is Phase.REACH and phases[-1] is Phase.HOLD
    final = plant.contact(width, 1.0)
    assert final.cf(MU) == pytest.approx(0.25, abs=cfg.delta_cf + 0.01)
    f_min = plant.weight / 2 / MU
    assert 1.2 < final.normal_force_n / f_min < 1.45  # 1/(1 - 0.25) = 1.33x the least force


def test_paper_filter_and_controller_in_one_tick_loop_run_without_nan():
    plant = ScriptedGrip()
    pf = ParticleFilter(PaperObservationModel(), FilterConfig(), rng=np.random.default_rng(0))
    c = GraspController(GraspConfig(contact_threshold_n=0.3))
    width = 45.0
    c.start(width)
    for tick in range(120):
        contact = plant.contact(width, min(1.0, tick / 30))
        est = pf.update(contact)
        out = c.step(contact, est.mean, width)
        assert np.isfinite(out.command.width_mm) and 0 <= out.command.position <= 255
        width = out.command.width_mm


def test_field_contact_detection_needs_no_per_object_threshold():
    """Reach ends when both pads show a contact patch, however light, with no F_n_thr."""
    cfg = GraspConfig(contact_detection="field", field_contact_points=6, contact_threshold_n=5.0)
    c = GraspController(cfg)
    c.start(50.0)
    light = grip(0.12)  # 36 points at 3.3 mN each: far below the 5 N threshold
    assert c.step(grip(0.0), MU, 50.0).phase is Phase.REACH
    out = c.step(light, MU, 49.5)
    assert out.phase is Phase.LOAD and "contact" in out.events
    thr = GraspController(GraspConfig(contact_threshold_n=5.0))
    thr.start(50.0)
    assert thr.step(light, MU, 50.0).phase is Phase.REACH  # the paper's test keeps closing


def test_field_contact_detection_wants_a_patch_on_both_pads():
    c = GraspController(GraspConfig(contact_detection="field"))
    c.start(50.0)
    one_sided = grasp_contact(
        [uniform_grip(1.0, 0.0), (np.zeros((400, 3)), np.tile([0.0, 0.0, 1.0], (400, 1)))]
    )
    assert c.step(one_sided, MU, 50.0).phase is Phase.REACH
    with pytest.raises(ConfigError, match="contact_detection"):
        GraspConfig(contact_detection="sonar")


def test_never_opens_to_a_count_that_held_almost_nothing_during_reach():
    """Kiwifruit-like: one count before contact the pads read 0.2 N, one count later 2.7 N; with
    F_n_thr = 0.7 N the law would open back to the 0.2 N count (cf is high on the table)."""
    cfg = GraspConfig(contact_threshold_n=0.7, min_load_ticks=1)
    c = GraspController(cfg)
    c.start(50.2)
    width = 50.2
    touch = ru.width_mm_to_position(50.2) + 1  # the first count that reaches 0.2 N
    firm = touch + 1

    def plant(w):
        p = ru.width_mm_to_position(w)
        return grip(2.7) if p >= firm else grip(0.2) if p >= touch else grip(0.0)

    for _ in range(60):
        out = c.step(plant(width), MU, width)
        width = out.command.width_mm
    assert out.command.position >= firm
    assert out.phase is Phase.LOAD and out.load_done  # as gentle as the contact allows


def _caught(out) -> bool:
    return any(e.startswith("catch") and e != "catch_hold" for e in out.events)


def _holding(cfg: GraspConfig, fn: float = 4.0, ft: float = 1.0) -> GraspController:
    """A controller in hold on a steady grip (cf 0.5 at MU: inside no band, but steady)."""
    c = _in_load(cfg)
    c.step(grip(fn, ft), MU, c.width_cmd_mm)
    c.request(Phase.LIFT, force=True)
    c.request(Phase.HOLD)
    for _ in range(10):  # a steady history of F_t / F_n at this grip
        c.step(grip(fn, ft), MU, c.width_cmd_mm)
    return c


def test_catch_reflex_closes_by_what_a_load_step_needs_in_one_tick():
    """A load step: F_t jumps at a steady grip until the contact slides (cf 0.05). With the reflex
    the controller closes in one tick by more than max_step_mm, at the catch speed; the paper's
    law alone moves max_step_mm."""
    on = GraspConfig(
        min_load_ticks=1, catch_step_mm=4.0, catch_gain=1.0, catch_stiffness_n_per_mm=2.0, force_cap_n=40.0
    )
    off = on.replace(catch_step_mm=0.0)
    steps = {}
    for name, cfg in (("on", on), ("off", off)):
        c = _holding(cfg)
        w = c.width_cmd_mm
        out = c.step(grip(4.0, 1.9), MU, w)  # +90 % load: cf 0.05, the contact slides
        steps[name] = (out.dx_mm, out.command.speed, _caught(out))
    assert steps["off"][0] <= off.max_step_mm + 1e-9 and not steps["off"][2]
    dx, speed, caught = steps["on"]
    assert caught and off.max_step_mm < dx <= on.catch_step_mm
    assert speed == ru.speed_to_register(on.catch_speed_mm_s) > ru.speed_to_register(on.speed_mm_s)
    # sliding: F_t understates the load, so the step doubles the grip (4 N more) at 2 N/mm before a
    # neighbouring count is known: 2 mm of travel
    assert dx == pytest.approx(2.0, abs=0.05)


def test_catch_reflex_on_a_ratio_jump_grows_the_grip_with_the_load():
    cfg = GraspConfig(min_load_ticks=1, catch_step_mm=4.0, catch_stiffness_n_per_mm=2.0)
    c = _holding(cfg)
    # mu 0.8: the ratio goes 0.25 -> 0.4 (x1.6; cf 0.69 -> 0.5, still in no danger at that mu):
    # the added 0.6 N of F_t needs 0.6 / (0.8 x 0.75) = 1 N more grip, 0.5 mm at 2 N/mm
    out = c.step(grip(4.0, 1.6), 0.8, c.width_cmd_mm)
    assert _caught(out) and out.dx_mm == pytest.approx(0.5, abs=0.05)
    c = _holding(cfg)
    out = c.step(grip(4.0, 1.2), 0.8, c.width_cmd_mm)  # +20 %: below catch_rise, the law's business
    assert not _caught(out)


def test_catch_reflex_fires_on_sliding_and_respects_the_force_cap():
    cfg = GraspConfig(min_load_ticks=1, catch_step_mm=4.0, force_cap_n=5.0)
    c = _holding(cfg, fn=4.0, ft=1.0)
    out = c.step(grip(4.0, 2.0), MU, c.width_cmd_mm)  # F_t = mu F_n: sliding, cf 0
    assert _caught(out)
    # one N of headroom to the cap at 2 N/mm: half a mm, not the doubling's 2 mm
    assert out.dx_mm == pytest.approx(0.5, abs=0.05)
    c2 = _holding(cfg, fn=5.0, ft=1.0)
    out = c2.step(grip(5.0, 2.5), MU, c2.width_cmd_mm)  # at the cap: no closing step at all
    assert out.dx_mm <= 0.0 and "force_cap" in out.events


def test_catch_reflex_ignores_noise_at_a_steady_load():
    cfg = GraspConfig(min_load_ticks=1, catch_step_mm=4.0)
    c = _holding(cfg, fn=4.0, ft=1.0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        out = c.step(grip(4.0, 1.0 * (1 + rng.normal(0, 0.03))), MU, c.width_cmd_mm)
        assert not _caught(out)


def test_catch_reflex_undoes_an_opening_step_that_made_the_contact_slip():
    """The law opens one step on a grip it believes too firm (a friction estimate above the
    truth); the contact then sheds load (F_t falls with F_n: it slips): the next tick closes back
    past the opened count at the catch speed and never reopens to it."""
    cfg = GraspConfig(min_load_ticks=1, catch_step_mm=4.0)
    c = _holding(cfg, fn=4.0, ft=0.8)  # cf 0.6 at MU: the law opens
    pos0 = ru.width_mm_to_position(c.width_cmd_mm)
    out = c.step(grip(4.0, 0.8), MU, c.width_cmd_mm)
    assert out.dx_mm < 0.0 and out.command.position < pos0
    opened_to = out.command.position
    out = c.step(grip(1.3, 0.5), MU, c.width_cmd_mm)  # F_t 0.8 -> 0.5 and cf 0.23: it slips out
    assert "catch_reopened" in out.events and out.command.position > opened_to
    assert out.command.speed == ru.speed_to_register(cfg.catch_speed_mm_s)
    for _ in range(30):  # back on a firm grip: the law opens again, but never to that count
        out = c.step(grip(4.0, 0.8), MU, c.width_cmd_mm)
        assert out.command.position > opened_to
    off = _holding(cfg.replace(catch_step_mm=0.0), fn=4.0, ft=0.8)
    off.step(grip(4.0, 0.8), MU, off.width_cmd_mm)
    assert "catch_reopened" not in off.step(grip(1.3, 0.5), MU, off.width_cmd_mm).events


def test_catch_reflex_leaves_a_soft_contact_that_keeps_its_margin_open():
    """On a soft contact an opening step shrinks the pressed area, so the measured F_t falls with
    F_n although nothing slips; with the margin kept (cf above target) the step is not undone."""
    cfg = GraspConfig(min_load_ticks=1, catch_step_mm=4.0)
    c = _holding(cfg, fn=4.0, ft=0.8)
    assert c.step(grip(4.0, 0.8), MU, c.width_cmd_mm).dx_mm < 0.0
    out = c.step(grip(1.6, 0.36), MU, c.width_cmd_mm)  # F_t -55 %, cf 0.55: margin kept
    assert not _caught(out)


def test_catch_reflex_follows_a_load_that_keeps_growing_and_never_loosens_while_it_grows():
    cfg = GraspConfig(min_load_ticks=1, catch_step_mm=4.0, catch_stiffness_n_per_mm=2.0)
    c = _holding(cfg, fn=4.0, ft=1.0)
    out = c.step(grip(4.0, 1.6), MU, c.width_cmd_mm)  # a load step: caught
    assert "catch_load" in out.events
    out = c.step(grip(5.0, 2.2), MU, c.width_cmd_mm)  # the ramp goes on (F_n up by the catch)
    assert "catch_follow" in out.events and out.dx_mm > 0.0
    # no catch in reach: F_t rising out of its noise blocks the law's opening step
    c = _holding(cfg, fn=4.0, ft=0.8)  # cf 0.6: the law opens on a steady load ...
    assert c.step(grip(4.0, 0.8), MU, c.width_cmd_mm).dx_mm < 0.0
    out = c.step(grip(4.0, 0.9), MU, c.width_cmd_mm)  # ... but not while the load grows
    assert "catch_hold" in out.events and out.dx_mm == 0.0


def test_catch_stack_never_opens_over_a_cliff_it_has_seen():
    """A soft, curved contact: the count the grasp rested on held 1.2 N, one count firmer holds 4 N.
    Once there the law sees a big margin and wants to open; with the reflex on it does not step back
    to a count whose grip, seen at rest, was under half the present one and too little for the load
    at the believed mu. The paper's law (reflex off) steps back; so does the reflex on a gentle slope."""

    def run(cfg: GraspConfig, loose_n: float, load_n: float = 0.5) -> tuple[int, int, tuple[str, ...]]:
        c = _in_load(cfg)
        p0 = ru.width_mm_to_position(c.width_cmd_mm)

        def plant() -> object:
            return grip(4.0 if ru.width_mm_to_position(c.width_cmd_mm) > p0 else loose_n, load_n)

        for _ in range(2):  # at rest on p0, cf in its band at the load on the table
            c.step(grip(loose_n, 0.45 * loose_n / 1.2), MU, c.width_cmd_mm)
        assert c.load_done
        c.request(Phase.LIFT, force=True)
        c.request(Phase.HOLD)
        for _ in range(20):  # the lift's load: cf under its band at p0, so the law closes
            out = c.step(plant(), MU, c.width_cmd_mm)
            if out.command.position > p0:
                break
        assert out.command.position == p0 + 1
        events: tuple[str, ...] = ()
        lowest = out.command.position
        for _ in range(5):
            out = c.step(plant(), MU, c.width_cmd_mm)
            events += out.events
            lowest = min(lowest, out.command.position)
        return p0, lowest, events

    on = GraspConfig(min_load_ticks=1, catch_step_mm=4.0, loose_ticks=1000)
    p0, pos, events = run(on, 1.2)
    assert pos == p0 + 1 and "short_hold" in events
    p0, pos, events = run(on.replace(catch_step_mm=0.0), 1.2)
    assert pos <= p0 and "short_hold" not in events
    p0, pos, events = run(on, 3.0, load_n=1.3)  # not a cliff: 3 N of 4 N
    assert pos <= p0 and "short_hold" not in events


def _noisy_hertz_grip(rng: np.random.Generator, fn: float, shear: float, sigma: float):
    """Both pads: a Hertz contact pressed with ``fn`` carrying ``shear`` along x, and ``sigma`` of noise
    per tangential component."""
    loads = hertz_loads(fn)
    area = loads > 0.002
    frames = []
    for _ in range(2):
        forces, normals = press(loads, np.where(area, shear / area.sum(), 0.0))
        forces = forces + rng.normal(0.0, sigma, forces.shape) * np.array([1.0, 1.0, 0.0])
        frames.append((forces, normals))
    return grasp_contact(frames)


@pytest.mark.parametrize("holding_load", ["magnitudes", "resultant"])
def test_the_holding_law_on_the_resultant_shear_holds_a_noisy_contact_at_its_margin(holding_load):
    """A grasp at its margin (cf 0.25 at the true load: 0.6 N of shear on 1 N at mu 0.8) with 3 mN of
    noise per component. F_t reads about 0.55 N above the shear (1.25 sigma per contact point), so the
    law on F_t sees the contact sliding and squeezes on every tick; on the resultant it holds."""
    rng = np.random.default_rng(7)
    cfg = GraspConfig(min_load_ticks=1, holding_load=holding_load)
    c = _in_load(cfg)
    c.request(Phase.LIFT, force=True)
    c.request(Phase.HOLD)
    start = c.width_cmd_mm
    closing = []
    for _ in range(30):
        out = c.step(_noisy_hertz_grip(rng, 1.0, 0.6, 0.003), 0.8, c.width_cmd_mm)
        closing.append(out.dx_mm)
    if holding_load == "magnitudes":
        assert min(closing) > 0.0 and start - c.width_cmd_mm > 10.0  # every tick a closing step
    else:
        # within one opening step of where it started (a noisy tick may take one), in the band
        assert abs(start - c.width_cmd_mm) <= cfg.max_open_step_mm + 1e-9
        assert out.cf == pytest.approx(0.25, abs=cfg.delta_cf)


def test_on_the_resultant_a_slide_is_caught_on_its_first_tick_not_when_the_median_follows():
    """The law reads the resultant's median over 8 ticks; the catch reflex's slide cue reads this tick's:
    a load that jumps to the friction limit (0.8 N of shear on 1 N at mu 0.8) is caught at once."""
    rng = np.random.default_rng(11)
    cfg = GraspConfig(min_load_ticks=1, holding_load="resultant", catch_step_mm=4.0)
    c = _in_load(cfg)
    c.request(Phase.LIFT, force=True)
    c.request(Phase.HOLD)
    for _ in range(12):
        out = c.step(_noisy_hertz_grip(rng, 1.0, 0.6, 0.001), 0.8, c.width_cmd_mm)
    assert not _caught(out)
    out = c.step(_noisy_hertz_grip(rng, 1.0, 0.8, 0.001), 0.8, c.width_cmd_mm)
    assert "catch_slide" in out.events and out.dx_mm >= ru.MM_PER_COUNT - 1e-9
    assert out.cf is not None and out.cf > cfg.catch_cf  # the law's own cf (the median) has not moved yet
