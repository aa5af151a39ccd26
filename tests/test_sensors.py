"""Sensor models: reproducibility, rates, latency, noise and bias statistics, config loading."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from aircraft import load_profile
from harness.sim.sensors import (
    SensorConfigError, SensorModel, euler_to_R_nb, load_sensor_config, synthetic_turn_truth, trajectory_from_truth,
)
from planner import G_MPS2, TurnPlanner, TurnRequest, Weights, load_envelope

DT = 0.02
QUIET = {k: 0.0 for k in ("gyro_noise_dps", "gyro_bias_walk_dps_rts", "gyro_bias_init_dps", "accel_noise_mps2",
                          "accel_bias_walk_mps2_rts", "accel_bias_init_mps2", "gps_pos_sigma_m", "gps_alt_sigma_m",
                          "gps_vel_sigma_mps", "baro_sigma_m", "mag_sigma_gauss", "airspeed_sigma_mps")}


@pytest.fixture(scope="module")
def plan():
    return TurnPlanner(load_envelope("ah1s"), 100).plan(TurnRequest(airspeed_kt=70, heading_change_deg=90),
                                                       Weights(970, 30)).trajectory


@pytest.fixture(scope="module")
def truth(plan):
    return synthetic_turn_truth(plan, DT, straight_before_s=3.0, straight_after_s=3.0)


def test_defaults_load_from_profile():
    c = load_sensor_config("ah1s")
    assert c.gps_rate_hz == 10.0 and c.gps_latency_s == 0.1 and c.gyro_noise_dps == 0.1
    assert c.mag_field_ned_gauss == (0.22, 0.012, 0.43)


def test_overrides_apply_and_bad_keys_name_the_key():
    assert load_sensor_config(overrides={"gps_pos_sigma_m": 3.0}).gps_pos_sigma_m == 3.0
    with pytest.raises(SensorConfigError, match="sensor override 'gps_sigma': unknown key"):
        load_sensor_config(overrides={"gps_sigma": 3.0})
    with pytest.raises(SensorConfigError, match=r"sensor overrides: sensors.gps_pos_sigma_m must be >= 0"):
        load_sensor_config(overrides={"gps_pos_sigma_m": -1.0})
    with pytest.raises(SensorConfigError, match=r"sensors.gps_rate_hz must be > 0"):
        load_sensor_config(overrides={"gps_rate_hz": 0})
    with pytest.raises(SensorConfigError, match=r"sensors.baro_sigma_m must be a finite number"):
        load_sensor_config(overrides={"baro_sigma_m": "loud"})


def test_profile_errors_name_file_and_key(tmp_path):
    good = tmp_path / "good.toml"
    src = load_profile("ah1s")[0].read_text()
    good.write_text(src.replace("[sensors]\n", "[sensors]\nbogus_key = 1\n"))
    with pytest.raises(SensorConfigError, match=r"good\.toml: unknown key sensors\.bogus_key"):
        load_sensor_config(str(good))
    missing = tmp_path / "missing.toml"
    missing.write_text(src.replace("baro_sigma_m = 0.3\n", ""))
    with pytest.raises(SensorConfigError, match=r"missing\.toml: missing key sensors\.baro_sigma_m"):
        load_sensor_config(str(missing))
    none = tmp_path / "none.toml"
    none.write_text("[envelope]\n")
    with pytest.raises(SensorConfigError, match=r"none\.toml: missing \[sensors\] table"):
        load_sensor_config(str(none))


def test_rate_above_imu_rate_is_rejected():
    with pytest.raises(SensorConfigError, match="gps_rate_hz = 100 Hz exceeds the IMU/control rate 50 Hz"):
        SensorModel(load_sensor_config(overrides={"gps_rate_hz": 100}), np.random.default_rng(0), 50.0)


def _frames(truth, seed, overrides=None, rate=1 / DT):
    model = SensorModel(load_sensor_config(overrides=overrides), np.random.default_rng(seed), rate)
    return model, [model.sample(s) for s in truth]


def _same(a, b):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y)):
            return False
    return True


def test_same_seed_gives_identical_frames(truth):
    _, a = _frames(truth[:300], 7)
    _, b = _frames(truth[:300], 7)
    _, c = _frames(truth[:300], 8)
    assert all(_same(x, y) for x, y in zip(a, b))
    assert not all(_same(x, y) for x, y in zip(a, c))


def _one_draw_at_a_time(truth, seed, rate=1 / DT):
    """The frames' noisy values as the model made them before it drew its normals in blocks: one
    ``Generator.normal`` call per sensor reading, in the model's order (the reference the blocks must match)."""
    c = load_sensor_config()
    rng, dt = np.random.default_rng(seed), 1.0 / rate
    bg = rng.normal(0.0, math.radians(c.gyro_bias_init_dps), 3)
    ba = rng.normal(0.0, c.accel_bias_init_mps2, 3)
    walk = np.array([math.radians(c.gyro_bias_walk_dps_rts)] * 3 + [c.accel_bias_walk_mps2_rts] * 3) * math.sqrt(dt)
    out = []
    for k, s in enumerate(truth):
        bg = bg + rng.standard_normal(3) * walk[:3]
        ba = ba + rng.standard_normal(3) * walk[3:]
        gyro = s.omega_b_rps + bg + rng.normal(0.0, math.radians(c.gyro_noise_dps), 3)
        accel = s.f_b_mps2 + ba + rng.normal(0.0, c.accel_noise_mps2, 3)
        gps = None
        if k % 5 == 0 and k >= 5:  # 10 Hz at 50 Hz, 0.1 s late
            old = truth[k - 5]
            gps = (old.p_ned_m + np.array([c.gps_pos_sigma_m] * 2 + [c.gps_alt_sigma_m]) * rng.standard_normal(3),
                   old.v_ned_mps + rng.normal(0.0, c.gps_vel_sigma_mps, 3))
        baro = s.alt_msl_m + rng.normal(0.0, c.baro_sigma_m) if k % 2 == 0 else None  # 25 Hz
        mag = (euler_to_R_nb(s.euler_rad).T @ np.array(c.mag_field_ned_gauss) + rng.normal(0.0, c.mag_sigma_gauss, 3)
               if k % 2 == 0 else None)
        aspd = s.airspeed_mps + rng.normal(0.0, c.airspeed_sigma_mps) if k % 2 == 0 else None
        out.append((gyro, accel, gps, baro, mag, aspd))
    return out


def test_block_drawn_noise_is_the_one_draw_at_a_time_stream(truth):
    """1,300 ticks: more than two blocks of normals and of schedule ticks, so the refills are crossed."""
    steps = (truth * 3)[:1300]
    steps = [dataclasses.replace(s, t_s=k * DT) for k, s in enumerate(steps)]
    _, frames = _frames(steps, 11)
    for k, (f, (gyro, accel, gps, baro, mag, aspd)) in enumerate(zip(frames, _one_draw_at_a_time(steps, 11))):
        assert f.gyro_rps.tolist() == gyro.tolist() and f.accel_mps2.tolist() == accel.tolist(), k
        assert (f.gps_p_ned_m is None) == (gps is None) and (f.baro_alt_m is None) == (baro is None), k
        if gps is not None:
            assert f.gps_p_ned_m.tolist() == gps[0].tolist() and f.gps_v_ned_mps.tolist() == gps[1].tolist(), k
        if baro is not None:
            assert f.baro_alt_m == baro and f.airspeed_mps == aspd, k
            # the magnetometer's rotation is the same matrix product written out, so equal to rounding only
            assert np.allclose(f.mag_b_gauss, mag, rtol=0, atol=1e-15), k


@pytest.mark.parametrize("rate_hz", [50.0, 25.0, 10.0, 7.3, 4.0, 1.0, 0.37])
def test_schedule_blocks_fire_on_the_ticks_due_says(rate_hz):
    from harness.sim.sensors import _Schedule

    s = _Schedule(rate_hz, 50.0, "x")
    for t0, n in ((0, 512), (512, 512), (1024, 37), (77, 5)):
        assert s.due_block(t0, n).tolist() == [s.due(k) for k in range(t0, t0 + n)]


def test_gps_rate_and_latency(truth):
    _, frames = _frames(truth[:200], 0, QUIET)
    ticks = [k for k, f in enumerate(frames) if f.gps_p_ned_m is not None]
    assert ticks == list(range(5, 200, 5))  # 10 Hz at 50 Hz, first fix once 0.1 s of data exists
    for k in ticks:  # exactly the truth 0.1 s (5 steps) earlier
        assert np.array_equal(frames[k].gps_p_ned_m, truth[k - 5].p_ned_m)
        assert np.array_equal(frames[k].gps_v_ned_mps, truth[k - 5].v_ned_mps)
    _, frames = _frames(truth[:200], 0, dict(QUIET, gps_rate_hz=4.0, gps_latency_s=0.06))
    ticks = [k for k, f in enumerate(frames) if f.gps_p_ned_m is not None]
    # 4 Hz = every 12.5 steps on average; 16 ticks are due in 4 s, the one at t=0 has no 0.06 s old data yet
    assert np.allclose(np.diff(ticks), 12.5, atol=0.5) and len(ticks) == 15 and ticks[0] == 13
    assert all(np.array_equal(frames[k].gps_p_ned_m, truth[k - 3].p_ned_m) for k in ticks)
    assert sum(f.baro_alt_m is not None for f in frames) == 100  # 25 Hz
    assert sum(f.mag_b_gauss is not None for f in frames) == 100


def test_quiet_sensors_read_truth(truth):
    _, frames = _frames(truth[:400], 0, QUIET)
    k = 399
    assert np.allclose(frames[k].gyro_rps, truth[k].omega_b_rps, atol=1e-15)
    assert np.allclose(frames[k].accel_mps2, truth[k].f_b_mps2, atol=1e-15)
    mag = [f for f in frames if f.mag_b_gauss is not None][-1]
    assert np.allclose(euler_to_R_nb(truth[mag_k := frames.index(mag)].euler_rad) @ mag.mag_b_gauss, [0.22, 0.012, 0.43])
    assert frames[mag_k].baro_alt_m == pytest.approx(truth[mag_k].alt_msl_m)


def test_noise_and_bias_walk_statistics(truth):
    state = truth[0]
    cfg = {"gyro_noise_dps": 0.1, "gyro_bias_walk_dps_rts": 0.01, "accel_bias_walk_mps2_rts": 0.002}
    model = SensorModel(load_sensor_config(overrides=cfg), np.random.default_rng(3), 1 / DT)
    biases, noise = [], []
    for _ in range(4000):
        frame = model.sample(state)
        biases.append(model.gyro_bias_rps.copy())
        noise.append(frame.gyro_rps - state.omega_b_rps - model.gyro_bias_rps)
    steps = np.diff(np.array(biases), axis=0)
    assert np.std(steps) == pytest.approx(math.radians(0.01) * math.sqrt(DT), rel=0.05)
    assert np.std(np.array(noise)) == pytest.approx(math.radians(0.1), rel=0.05)
    inits = np.array([SensorModel(load_sensor_config(), np.random.default_rng(s), 50).gyro_bias_rps for s in range(400)])
    assert np.std(inits) == pytest.approx(math.radians(0.1), rel=0.1)


def test_synthetic_truth_is_a_consistent_coordinated_turn(plan, truth):
    flown = trajectory_from_truth(truth)
    assert math.degrees(flown.delta_psi) == pytest.approx(90.0, abs=0.5)
    assert flown.upsilon == pytest.approx(plan.upsilon, rel=1e-3)
    k = int(np.argmax(np.abs(flown.phi)))
    s = truth[k]
    phi = s.euler_rad[0]
    # the accelerometer does not see bank: it reads ~ (0, 0, -g / cos phi) (plus the 2 deg pitch's share)
    assert abs(s.f_b_mps2[1]) < 0.05
    assert s.f_b_mps2[2] == pytest.approx(-G_MPS2 / math.cos(phi) * math.cos(s.euler_rad[1]), rel=2e-3)
    # and the velocity derivative is the specific force plus gravity in NED
    dv = (truth[k + 1].v_ned_mps - truth[k - 1].v_ned_mps) / (2 * DT)
    assert np.allclose(euler_to_R_nb(s.euler_rad) @ s.f_b_mps2 + [0, 0, G_MPS2], dv, atol=0.02)
    # positions: the plan's first node is passed 3 s in, at the plan's position
    k0 = int(round(3.0 / DT))
    assert truth[k0].p_ned_m[:2] == pytest.approx([plan.x[0], plan.y[0]], abs=1e-9)


def test_sample_wire_gives_the_frames_the_hil_sensor_bytes_and_the_record_of_sample(truth):
    # the sim node's one path (SensorModel.sample_wire) against sample + mavlink_adapter.hil_sensor_fields + the
    # loop's record row: the same frames, HIL_SENSOR payloads byte for byte, the same record, on every sensor mix
    from harness.sim import mavlink_adapter as ad
    from harness.sim.loop import _NAN3

    pack = ad.MAV.mavlink_map[ad.MSG_ID_HIL_SENSOR].unpacker.pack
    _, frames = _frames(truth, 4)
    model = SensorModel(load_sensor_config(), np.random.default_rng(4), 1 / DT)
    rec = np.full((len(truth), 12), -1.0)
    seen = set()
    for k, s in enumerate(truth):
        frame, bits, wire = model.sample_wire(s, rec, k)
        ref = frames[k]
        assert _same(frame, ref)
        t_us = int(round(s.t_s * 1e6))
        assert pack(t_us, *wire.tolist(), bits, 0) == pack(*ad.hil_sensor_fields(t_us, ref))
        gps = ref.gps_p_ned_m
        row = (s.t_s, *ref.gyro_rps.tolist(), *ref.accel_mps2.tolist(), *(_NAN3 if gps is None else gps.tolist()),
               math.nan if ref.baro_alt_m is None else ref.baro_alt_m,
               math.nan if ref.airspeed_mps is None else ref.airspeed_mps)
        assert np.array_equal(rec[k], np.array(row), equal_nan=True)
        seen.add((bits, gps is not None))
    assert {(0x3F, False), (0x3F, True), (0x1FFF, False)} <= seen  # IMU alone, with GPS, with baro, mag and pitot
