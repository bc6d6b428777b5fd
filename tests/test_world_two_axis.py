"""The two-axis world: tilt-then-spin kinematics, the bench's own errors, backlash,
and the one-axis world left exactly as it was."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.frames import plate_attitude, rot_x, rot_y
from common.plate import PlatePlant
from common.profiles import resolve_profile
from drivers.mock.backlash import ENGAGE_S, Backlash
from drivers.mock.streams import COUNTS_PER_TURN, simulate_blocks
from drivers.mock.world import (
    NON_PERPENDICULAR_SIGMA_DEG,
    PLAY_DEG,
    TILT_AXIS_SIGMA_DEG,
    TILT_ZERO_SIGMA_DEG,
    BenchErrors,
    World,
    describe_truth_constants,
)
from recordings.blocks import TruthSamples, TurntableSamples

RPM = 2 * math.pi / 60


def two_axis_world(error_model="ideal", seed=1, rotor_arm=None, stator_arm=None, **base):
    cfg = load_config(None, two_axis=True)
    imus = tuple(
        replace(
            i,
            lever_arm_m=(
                (rotor_arm if i.role == "rotor" else stator_arm)
                if (rotor_arm if i.role == "rotor" else stator_arm) is not None
                else i.lever_arm_m
            ),
        )
        for i in cfg.imus
    )
    cfg = replace(
        cfg,
        imus=imus,
        simulation=replace(cfg.simulation, seed=seed, error_model=error_model),
        base=replace(cfg.base, **base),
    )
    return World(cfg)


def hold(world, phi_deg, theta_deg, t=0.0):
    """Move both servos to fixed angles; returns a time when both are at rest."""
    world.tilt.command_position(t, math.radians(phi_deg), 0.5, 2.0)
    world.plate.command_position(t, math.radians(theta_deg), 1.0, 3.0)
    return t + 10.0


def in_plate(imu, f_sensor):
    """Sensor-axes rows back into the frame the sensor is mounted in (T or F)."""
    return f_sensor @ imu.mount_true.T


# -- gravity and rates at fixed tilts: closed forms ---------------------------------------
@pytest.mark.parametrize(
    ("phi", "theta", "f_rotor", "f_stator"),
    [
        (0.0, 0.0, (0, 0, 1), (0, 0, 1)),  # spin axis up
        (180.0, 0.0, (0, 0, -1), (0, 0, -1)),  # turned over: axis down
        (90.0, 0.0, (-1, 0, 0), (-1, 0, 0)),  # axis horizontal, along x_B
        (90.0, 90.0, (0, 1, 0), (-1, 0, 0)),  # ... and the plate turned a quarter
        (-90.0, 0.0, (1, 0, 0), (1, 0, 0)),
    ],
)
def test_gravity_in_the_sensor_frames_at_fixed_tilts(phi, theta, f_rotor, f_stator):
    w = two_axis_world(rotor_arm=(0.0, 0.0, 0.0))
    t = np.array([hold(w, phi, theta)])
    g = w.gravity
    rotor, stator = w.imu("rotor"), w.imu("stator")
    tr = rotor.truth(t)
    np.testing.assert_allclose(
        in_plate(rotor, tr.specific_force)[0], g * np.array(f_rotor), atol=1e-9
    )
    assert tr.tilt_angle[0] == pytest.approx(math.radians(phi))
    assert tr.plate_angle[0] == pytest.approx(math.radians(theta))
    ts = stator.truth(t)
    np.testing.assert_allclose(
        in_plate(stator, ts.specific_force)[0], g * np.array(f_stator), atol=1e-9
    )
    # Earth rate turns with them: rotor rate = C_BT^T w_B, stator Ry(phi)^T w_B
    c = plate_attitude(math.radians(phi), math.radians(theta))
    np.testing.assert_allclose(in_plate(rotor, tr.rate)[0], c.T @ w.base.w0, atol=1e-15)
    np.testing.assert_allclose(
        in_plate(stator, ts.rate)[0], rot_y(math.radians(phi)).T @ w.base.w0, atol=1e-15
    )


def test_pure_tilt_rotation_rate_in_stator_and_rotor():
    w = two_axis_world()
    w.plate.command_position(0.0, math.radians(30.0), 1.0, 3.0)  # spin parked at 30 deg
    w.tilt.command_position(5.0, math.radians(90.0), 0.5, 2.0)  # cruise at 0.5 rad/s
    t = np.linspace(5.5, 7.5, 50)
    phi, phi_d, _ = w.tilt_load(t)
    np.testing.assert_allclose(phi_d, 0.5)
    st = in_plate(w.imu("stator"), w.imu("stator").truth(t).rate)
    earth_f = np.einsum("nji,j->ni", rot_y(phi), w.base.w0)
    np.testing.assert_allclose(st - earth_f, np.tile([0.0, 0.5, 0.0], (t.size, 1)), atol=1e-15)
    ro = in_plate(w.imu("rotor"), w.imu("rotor").truth(t).rate)
    th = math.radians(30.0)
    earth_t = np.einsum("nji,j->ni", plate_attitude(phi, th), w.base.w0)
    # the tilt axis y seen from the plate turned by 30 deg: (sin 30, cos 30, 0)
    want = 0.5 * np.array([math.sin(th), math.cos(th), 0.0])
    np.testing.assert_allclose(ro - earth_t, np.tile(want, (t.size, 1)), atol=1e-15)


def test_lever_arm_centripetal_term_with_the_axis_horizontal():
    arm = np.array([0.03, -0.02, 0.05])
    w = two_axis_world(rotor_arm=tuple(arm))
    w.tilt.command_position(0.0, math.radians(90.0), 0.5, 2.0)
    rate = 6 * RPM
    w.plate.command_velocity(10.0, rate, 3.0)
    t = np.linspace(12.0, 20.0, 400)
    imu = w.imu("rotor")
    tr = imu.truth(t)
    f = in_plate(imu, tr.specific_force)
    theta = tr.plate_angle
    gravity = w.gravity * np.stack([-np.cos(theta), np.sin(theta), 0 * theta], axis=1)
    # omega x (omega x r) = -omega^2 (r_x, r_y, 0): towards the axis, none along it
    np.testing.assert_allclose(
        f - gravity, np.tile(-(rate**2) * arm * [1, 1, 0], (t.size, 1)), atol=1e-12
    )


def _numeric_truth(world, r_plate, r_tilt, t, h=2e-4):
    """Independent of the world's formulas: the sensors' positions and attitudes from
    the load angles, differentiated numerically."""
    rot = world.bench.base_rotation
    beta = world.bench.non_perpendicularity

    def attitudes(tt):
        phi = world.tilt_load(tt)[0]
        theta = world.spin_load(tt)[0]
        return rot @ plate_attitude(phi, theta, beta), rot @ rot_y(phi)

    ts = np.stack([t - h, t, t + h])  # (3, n)
    cs, fs = attitudes(ts.ravel())
    cs, fs = cs.reshape(3, -1, 3, 3), fs.reshape(3, -1, 3, 3)
    f0, w0 = world.base.f0, world.base.w0
    out = []
    for c, r in ((cs, r_plate), (fs, r_tilt)):
        p = c @ r  # (3, n, 3) positions in B0
        acc = (p[2] - 2 * p[1] + p[0]) / h**2
        cdot = (c[2] - c[0]) / (2 * h)
        skew = np.swapaxes(c[1], -1, -2) @ cdot
        omega = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
        ct = np.swapaxes(c[1], -1, -2)
        out.append((ct @ (f0 + acc)[..., None])[..., 0])
        out.append(omega + (ct @ w0[:, None])[..., 0])
    return out


def test_tilt_and_spin_together_match_a_numerical_derivation():
    """Both axes moving and accelerating, non-perpendicular axes, a tilted base frame
    and 3-D lever arms on both sensors: the closed-form truth equals the sensors'
    attitudes and positions differentiated numerically."""
    rotor_arm, stator_arm = np.array([0.03, -0.02, 0.05]), np.array([0.01, 0.02, -0.03])
    w = two_axis_world(
        "realistic", seed=5, rotor_arm=tuple(rotor_arm), stator_arm=tuple(stator_arm)
    )
    assert w.bench.non_perpendicularity != 0 and w.bench.tilt_axis_tilt != 0
    w.plate.command_velocity(0.0, 6 * RPM, 3.0)
    w.tilt.command_position(1.0, math.radians(120.0), 0.5, 2.0)
    w.plate.command_velocity(2.0, -6 * RPM, 0.5)  # a slow reversal while the tilt cruises
    t = np.linspace(2.2, 3.0, 41)  # tilt cruising, spin decelerating, both servos engaged
    f_r, w_r, f_s, w_s = _numeric_truth(w, rotor_arm, stator_arm, t)
    rotor, stator = w.imu("rotor"), w.imu("stator")
    tr, ts = rotor.truth(t), stator.truth(t)
    np.testing.assert_allclose(in_plate(rotor, tr.specific_force), f_r, atol=2e-7)
    np.testing.assert_allclose(in_plate(rotor, tr.rate), w_r, atol=1e-9)
    np.testing.assert_allclose(in_plate(stator, ts.specific_force), f_s, atol=2e-7)
    np.testing.assert_allclose(in_plate(stator, ts.rate), w_s, atol=1e-9)
    # the tangential term is really exercised: the spin decelerates at 0.5 rad/s^2 (+ripple)
    assert np.abs(w.spin_load(t)[2]).min() > 0.45


def test_fast_path_at_rest_equals_the_general_path():
    w = two_axis_world(
        "realistic", seed=2, rotor_arm=(0.03, -0.02, 0.05), stator_arm=(0.01, 0, 0.02)
    )
    w.tilt.command_position(0.0, math.radians(-90.0), 0.5, 2.0)
    w.plate.command_velocity(5.0, 6 * RPM, 3.0)
    t = np.linspace(8.0, 9.0, 500)
    for imu in w.imus.values():
        assert w.tilt_at_rest(t) is not None
        fast = imu._kinematics_two_axis(t, fast=True)
        slow = imu._kinematics_two_axis(t, fast=False)
        for a, b in zip(fast, slow, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert w.tilt_at_rest(np.linspace(0.5, 1.0, 10)) is None  # moving


# -- the bench's own errors -----------------------------------------------------------------
def test_bench_errors_are_drawn_per_seed_with_their_sigmas():
    draws = [BenchErrors.draw(np.random.default_rng(s), True) for s in range(3000)]
    arr = np.array([[d.tilt_axis_tilt, d.tilt_zero, d.non_perpendicularity] for d in draws])
    want = np.radians([TILT_AXIS_SIGMA_DEG, TILT_ZERO_SIGMA_DEG, NON_PERPENDICULAR_SIGMA_DEG])
    np.testing.assert_allclose(arr.std(axis=0), want, rtol=0.06)
    np.testing.assert_allclose(arr.mean(axis=0), 0.0, atol=4 * want.max() / math.sqrt(3000))
    plays = np.degrees([[d.spin_play, d.tilt_play] for d in draws])
    assert plays.min() >= PLAY_DEG[0] and plays.max() <= PLAY_DEG[1]
    offs = np.array([[d.spin_offset0, d.tilt_offset0] for d in draws])
    assert np.all(np.abs(offs) <= np.radians(plays) / 2)
    # other levels: none of them
    zero = BenchErrors.draw(np.random.default_rng(0), False)
    assert all(v == 0.0 for v in vars(zero).values())


def test_truth_constants_record_the_bench_errors():
    w = two_axis_world("realistic", seed=4)
    b = describe_truth_constants(w)["bench"]
    rot = np.array(b["base_rotation"])
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-15)
    # the tilt axis's elevation and the level reading's error are its two angles
    np.testing.assert_allclose(
        rot @ [0, 1, 0], [0, math.cos(b["tilt_axis_tilt_rad"]), math.sin(b["tilt_axis_tilt_rad"])]
    )
    ey = b["tilt_zero_rad"]
    np.testing.assert_allclose(rot_x(-b["tilt_axis_tilt_rad"]) @ rot, rot_y(ey), atol=1e-15)
    assert b["spin_lag_rad"] == pytest.approx(b["spin_play_rad"] / 2)
    assert b["non_perpendicularity_rad"] == w.bench.non_perpendicularity
    # the still stator sees the specific force the bench entry gives, turned by its
    # true tilt (at level reading; the load sits somewhere inside the tilt's play)
    st = w.imu("stator")
    tr = st.truth(np.array([0.5]))
    phi = tr.tilt_angle[0]
    assert phi == b["tilt_offset0_rad"] and abs(phi) <= b["tilt_lag_rad"]
    f = in_plate(st, tr.specific_force)[0]
    np.testing.assert_allclose(f, rot_y(phi).T @ b["specific_force_b"], atol=1e-12)
    ideal = describe_truth_constants(two_axis_world("ideal"))["bench"]
    assert ideal["tilt_zero_rad"] == 0.0 and ideal["spin_play_rad"] == 0.0
    assert "bench" not in describe_truth_constants(World(load_config()))


# -- backlash -------------------------------------------------------------------------------
def play_by_steps(horn: np.ndarray, half: float, load0: float) -> np.ndarray:
    """The play operator stepped sample by sample: the reference."""
    out = np.empty_like(horn)
    x = load0
    for i, h in enumerate(horn):
        x = min(max(x, h - half), h + half)
        out[i] = x
    return out


def test_backlash_lags_by_half_the_play_and_stands_still_at_reversal():
    p = PlatePlant(ripple_fraction=0.0)
    play = math.radians(0.04)
    bl = Backlash(p, play)
    p.command_velocity(0.0, 0.2, 1.0)
    p.command_velocity(5.0, -0.2, 1.0)  # reverses at t = 5.2
    t = np.linspace(0.0, 10.0, 100_001)
    s = p.state(t)
    load, rate, _ = bl.at(t)
    np.testing.assert_allclose(load, play_by_steps(s.angle, play / 2, s.angle[0]), atol=1e-15)
    driving = (t > 1.0) & (t < 5.0)
    np.testing.assert_allclose(s.angle[driving] - load[driving], play / 2, atol=1e-15)
    np.testing.assert_allclose(rate[driving], s.rate[driving])
    back = t > 7.0
    np.testing.assert_allclose(load[back] - s.angle[back], play / 2, atol=1e-15)
    # after the reversal the load stands still while the horn crosses the whole play
    dead = (t > 5.2) & (s.angle > s.angle.max() - play)
    assert dead.sum() > 100
    assert np.ptp(load[dead]) == 0.0 and np.all(rate[dead] == 0.0)
    # a swing smaller than the play never moves the load
    q = PlatePlant(ripple_fraction=0.0)
    bq = Backlash(q, play)
    q.command_position(0.0, 0.3 * play, 1.0, 1.0)
    q.command_position(1.0, -0.3 * play, 1.0, 1.0)
    assert np.ptp(bq.at(np.linspace(0, 2, 1000))[0]) == 0.0


def test_backlash_does_not_depend_on_who_asks_first():
    """Commands arriving as a session goes, reads in blocks in any order, the plant
    forgetting its past, with ripple: the same load as one evaluation of the whole
    trajectory, and as the play operator stepped through time."""
    rng = np.random.default_rng(3)
    play = math.radians(0.05)
    live, whole = PlatePlant(ripple_fraction=0.005), PlatePlant(ripple_fraction=0.005)
    bl = Backlash(live, play, offset0=0.3 * play / 2)
    got: dict[float, tuple[float, float, float]] = {}
    t_cmd = 0.0
    for k in range(40):
        # a command, then readers asking for scattered recent times, and a dense block
        # (so the impacts of re-engaging, 2 ms long, are asked about too)
        goal, rate = rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.02)
        for p in (live, whole):
            if k % 3 == 0:
                p.command_position(t_cmd, goal, 0.05, 0.5)
            else:
                p.command_velocity(t_cmd, rate, 0.2)
        blocks = [t_cmd + rng.uniform(-0.2, 0.5, size=rng.integers(1, 50)) for _ in range(3)]
        blocks.insert(int(rng.integers(0, 4)), t_cmd + np.arange(0.0, 0.5, 2.5e-4))
        for tt in blocks:
            tt = tt[tt >= 0]
            for ti, *li in zip(tt, *bl.at(tt), strict=True):
                got.setdefault(float(ti), tuple(li))  # the first answer for that time
        t_cmd += 0.5
        if k % 7 == 6:
            live.forget_before(t_cmd - 1.0)
    ts = np.array(sorted(got))
    first = np.array([got[x] for x in ts]).T
    # every time asked lay before the next command, so its answer was final: the same
    # as one model of the whole trajectory asked once, and as the operator stepped
    once = np.array(Backlash(whole, play, offset0=0.3 * play / 2).at(ts))
    np.testing.assert_array_equal(first, once)
    assert np.abs(once[2]).max() > 1.0  # impacts were among the answers
    recent = ts >= t_cmd - 1.0  # what the forgetting plant still holds, asked again
    np.testing.assert_array_equal(np.array(bl.at(ts[recent])), once[:, recent])
    once = once[0]
    grid = np.linspace(0.0, ts.max(), 400_001)
    load0 = whole.state(0.0).angle[0] + 0.3 * play / 2
    ref = play_by_steps(whole.state(grid).angle, play / 2, load0)
    np.testing.assert_allclose(np.interp(ts, grid, ref), once, atol=2e-7)
    assert np.ptp(once) > 10 * play  # it moved, through many reversals


def test_backlash_impact_carries_the_load_to_the_horn_rate():
    """Taken along again after a reversal, the load's rate jumps to the horn's: its
    acceleration (what a lever arm feels) integrates to that rate change."""
    p = PlatePlant(ripple_fraction=0.005)
    play = math.radians(0.05)
    bl = Backlash(p, play)
    p.command_velocity(0.0, 0.2, 1.0)
    p.command_velocity(3.0, -0.2, 1.0)
    t = np.arange(2.0, 5.0, 1e-5)
    angle, rate, acc = bl.at(t)
    # the horn reverses at 3.2 s; crossing the play (2h at 1 rad/s^2) takes sqrt(2 play)
    jump = int(np.argmax(np.diff(rate) < -0.02))  # the load is taken along at once
    cross = math.sqrt(2 * play)
    assert t[jump] == pytest.approx(3.2 + cross, abs=1e-3) and rate[jump] == 0.0
    assert rate[jump + 1] == pytest.approx(-cross, rel=0.02)  # the horn's rate then
    smooth = np.ones(t.size - 1, bool)
    smooth[jump] = False
    np.testing.assert_allclose(
        (np.diff(angle) / 1e-5)[smooth], (0.5 * (rate[1:] + rate[:-1]))[smooth], atol=1e-6
    )
    # the acceleration integrates to the rate, the jump included (outside the impact)
    integral = np.cumsum(0.5 * (acc[1:] + acc[:-1])) * 1e-5
    outside = np.abs(t[1:] - t[jump]) > ENGAGE_S + 1e-4
    np.testing.assert_allclose(integral[outside], (rate[1:] - rate[0])[outside], atol=2e-5)
    assert acc[jump + 1] < -0.9 * cross / ENGAGE_S  # the impact is there


def test_world_encoder_reads_the_horn_imus_see_the_load():
    w = two_axis_world("realistic", seed=6)
    w.plate.command_velocity(0.0, 6 * RPM, 3.0)
    w.tilt.command_position(0.0, math.radians(90.0), 0.5, 2.0)
    t = np.linspace(1.0, 2.0, 11)  # both driven in + direction
    horn = w.plate.state(t).angle
    np.testing.assert_allclose(horn - w.spin_load(t)[0], w.bench.spin_play / 2, atol=1e-15)
    tilt_horn = w.tilt.state(t).angle
    np.testing.assert_allclose(tilt_horn - w.tilt_load(t)[0], w.bench.tilt_play / 2, atol=1e-15)
    np.testing.assert_allclose(w.imu("rotor").truth(t).plate_angle, w.spin_load(t)[0])
    # a one-axis world has no play
    w1 = World(load_config())
    w1.plate.command_velocity(0.0, 6 * RPM, 3.0)
    np.testing.assert_array_equal(w1.imu("rotor").truth(t).plate_angle, w1.plate.state(t).angle)


# -- the one-axis world is unchanged ----------------------------------------------------------
#: computed with the world as it was before the two-axis bench (commit 0e027f0)
ONE_AXIS_BEFORE = {
    "realistic/rotor": {
        "accel": [5.71445377220698, 5.448712113162065, 5.483716006305346],
        "gyro": [-0.2902354787973687, -0.3000849076525041, -0.28897515687918446],
        "f": [5.620897671934504, 5.7008264335074275, 5.673727171739263],
        "ang": -0.4249581385689354,
    },
    "realistic/stator": {
        "accel": [0.1742221620470352, 0.13140711671533742, 9.589730228268033],
        "gyro": [0.00391399736515247, 0.0021723976550559023, -0.005753589315074511],
        "f": [0.02090189898569279, 0.05819218577497713, 9.812300695553342],
        "ang": 0.0,
    },
    "noise-only/rotor": {
        "accel": [5.851664637536676, 5.504519435088985, 5.484040192667907],
        "gyro": [-0.24441470303788487, -0.24926581629511094, -0.24468148800168177],
        "f": [5.661711390981016, 5.668782458792881, 5.665246924886949],
        "ang": -0.45783333333333387,
    },
}


@pytest.mark.parametrize("key", sorted(ONE_AXIS_BEFORE))
def test_one_axis_world_gives_exactly_the_numbers_it_gave_before(key):
    level, name = key.split("/")
    cfg = load_config()
    w = World(replace(cfg, simulation=replace(cfg.simulation, seed=7, error_model=level)))
    w.plate.command_velocity(0.0, 6 * RPM, 3.0)
    w.plate.command_position(5.0, 1.0, 1.0, 2.0)
    w.plate.command_velocity(9.0, -0.5, 3.0)
    imu = w.imus[name]
    t = np.arange(0, 12000) / (1000.0 * (1 + imu.odr_error))
    r = imu.read(t)
    tr = imu.pop_truth()
    want = ONE_AXIS_BEFORE[key]
    assert r.accel[4999].tolist() == want["accel"]
    assert r.gyro[7777].tolist() == want["gyro"]
    assert tr.specific_force[11999].tolist() == want["f"]
    assert tr.plate_angle[11999] == want["ang"]
    assert not tr.tilt_angle.any()


# -- the fast stream ------------------------------------------------------------------------
def test_simulate_blocks_plays_and_reads_the_tilt():
    cfg = load_config(None, two_axis=True)
    world = World(cfg)
    spin, tilt, truth = [], [], []
    for b in simulate_blocks(cfg, resolve_profile("two-axis:dwell_s=60"), 70.0, world=world):
        if isinstance(b, TurntableSamples):
            (tilt if b.axis == "tilt" else spin).append(b)
        elif isinstance(b, TruthSamples) and b.name == "rotor":
            truth.append(b)
    assert len(spin) == len(tilt)
    t_ns = np.concatenate([b.t_ns for b in tilt])
    np.testing.assert_array_equal(t_ns, np.concatenate([b.t_ns for b in spin]))
    counts = np.concatenate([b.position for b in tilt])
    angle = np.concatenate([b.angle for b in tilt])
    np.testing.assert_array_equal(angle, counts * (2 * math.pi / COUNTS_PER_TURN))  # quantised
    t = t_ns * 1e-9
    assert np.all(counts[t < 60.0] == 0)
    assert counts[-1] == COUNTS_PER_TURN // 4  # 90 degrees, the second dwell
    # the truth's tilt is the load's: within the play and a count of the reading
    tr_t = np.concatenate([b.t_ns for b in truth]) * 1e-9
    tr_phi = np.concatenate([b.tilt_angle for b in truth])
    read = np.interp(tr_t, t, angle)
    still = (tr_t < 59.0) | (tr_t > 65.0)
    tol = world.bench.tilt_play / 2 + math.pi / COUNTS_PER_TURN + 1e-6
    assert np.abs(tr_phi[still] - read[still]).max() <= tol
    # one-axis benches: no tilt blocks, no tilt truth
    one = list(simulate_blocks(load_config(), resolve_profile("carousel"), 1.0))
    assert all(b.axis == "spin" for b in one if isinstance(b, TurntableSamples))
    assert all(b.tilt_angle is None for b in one if isinstance(b, TruthSamples))
