import dataclasses

import numpy as np
import pytest

from neurofeat.data import ECDSequence, concatenate_events, simulate, write_ecd_sequence
from neurofeat.data.labeller import project_with_depth
from neurofeat.data.simulator import (
    EventGenerator,
    EventModelConfig,
    SimulatorConfig,
    TrajectoryConfig,
    load_texture,
    make_scene,
)

IDEAL = EventModelConfig.ideal()
STATIC = TrajectoryConfig(translation_amplitude_m=(0, 0, 0), rotation_amplitude_deg=(0, 0, 0))


@pytest.fixture(scope="module")
def short_sequence():
    return simulate(SimulatorConfig(duration_s=0.2, seed=3))


def test_one_event_per_threshold_at_interpolated_times():
    gen = EventGenerator(IDEAL, np.zeros(3), np.random.default_rng(0))
    gen.step(np.zeros(3), np.array([0.65, -0.45, 0.1]), 0.0, 1000.0)
    t, pixel, polarity = gen.collect()
    order = np.lexsort((t, pixel))
    t, pixel, polarity = t[order], pixel[order], polarity[order]
    assert pixel.tolist() == [0, 0, 0, 1, 1]
    assert polarity.tolist() == [1, 1, 1, 0, 0]
    expected = [1000 * k * 0.2 / 0.65 for k in (1, 2, 3)] + [1000 * k * 0.2 / 0.45 for k in (1, 2)]
    np.testing.assert_allclose(t, expected)
    np.testing.assert_allclose(gen.ref, [0.6, -0.4, 0.0])


def test_refractory_period_drops_close_crossings_but_moves_the_reference():
    config = dataclasses.replace(IDEAL, refractory_us=500.0)
    gen = EventGenerator(config, np.zeros(1), np.random.default_rng(0))
    gen.step(np.zeros(1), np.array([0.65]), 0.0, 1000.0)
    t, _, _ = gen.collect()
    np.testing.assert_allclose(t, [1000 * 0.2 / 0.65, 1000 * 0.6 / 0.65])
    np.testing.assert_allclose(gen.ref, [0.6])


def test_per_pixel_threshold_mismatch_is_fixed_and_per_event_noise_varies():
    config = dataclasses.replace(IDEAL, threshold_sigma_pixel=0.1, threshold_sigma_event=0.05)
    gen = EventGenerator(config, np.zeros(1000), np.random.default_rng(1))
    assert np.std(gen.c_pixel[1]) == pytest.approx(0.02, rel=0.2)
    before = gen.c_now.copy()
    gen.step(np.zeros(1000), np.full(1000, 1.0), 0.0, 1000.0)
    changed = gen.c_now[1] != before[1]
    assert changed.all()  # every pixel fired and redrew its ON threshold
    np.testing.assert_array_equal(gen.c_now[0], before[0])  # OFF thresholds untouched


def test_ideal_events_integrate_to_the_log_intensity_change():
    config = SimulatorConfig(
        duration_s=0.1, frame_rate_hz=50, events=IDEAL, seed=5, with_depth=False
    )
    seq = simulate(config)
    assert seq.frame_t_us[-1] == 100_000
    eps = IDEAL.log_eps
    i0, i1 = (seq.frames[k].astype(np.float64) / 255 for k in (0, -1))
    delta = np.log(i1 + eps) - np.log(i0 + eps)
    quantisation = 2 * np.log((np.minimum(i0, i1) + 0.5 / 255 + eps) / (np.minimum(i0, i1) + eps))
    ev = seq.events
    signed = np.zeros(i0.shape)
    np.add.at(signed, (ev.y, ev.x), np.where(ev.p == 1, IDEAL.threshold_pos, -IDEAL.threshold_neg))
    assert len(ev) > 5_000
    assert np.all(np.abs(signed - delta) < IDEAL.threshold_pos + quantisation + 1e-9)


def test_same_config_gives_identical_output_and_seed_changes_it():
    config = SimulatorConfig(duration_s=0.05, width=80, height=60, seed=11)
    a, b = simulate(config), simulate(config)
    for field in ("t", "x", "y", "p"):
        np.testing.assert_array_equal(getattr(a.events, field), getattr(b.events, field))
    np.testing.assert_array_equal(a.frames, b.frames)
    c = simulate(dataclasses.replace(config, seed=12))
    assert len(c.events) != len(a.events) or not np.array_equal(c.events.t, a.events.t)


def test_static_camera_fires_only_noise_events():
    events = dataclasses.replace(
        IDEAL, hot_pixel_fraction=10 / (120 * 90), hot_pixel_rate_hz=2000.0, shot_noise_rate_hz=2.0
    )
    config = SimulatorConfig(
        width=120, height=90, duration_s=0.2, trajectory=STATIC, events=events, with_depth=False
    )
    seq = simulate(config)
    ev = seq.events
    pixel = ev.y.astype(np.int64) * 120 + ev.x
    counts = np.bincount(pixel, minlength=120 * 90)
    hot = np.argsort(counts)[-10:]
    hot_events = counts[hot].sum()
    assert hot_events == pytest.approx(10 * 2000 * 0.2, rel=0.1)
    for h in hot:  # a hot pixel keeps one polarity (shot noise may add the odd other one)
        share_on = ev.p[pixel == h].mean()
        assert min(share_on, 1 - share_on) < 0.05
    shot = len(ev) - hot_events
    assert shot == pytest.approx(2.0 * 120 * 90 * 0.2, rel=0.15)
    assert np.all(np.diff(ev.t) >= 0)
    silent = simulate(dataclasses.replace(config, events=IDEAL))
    assert len(silent.events) == 0  # no motion, no noise: no flicker events at all


def test_timestamp_jitter_keeps_the_events_and_sorts_them():
    base = SimulatorConfig(duration_s=0.05, width=80, height=60, seed=2, with_depth=False)
    exact = simulate(dataclasses.replace(base, events=IDEAL))
    jittered = simulate(
        dataclasses.replace(base, events=dataclasses.replace(IDEAL, timestamp_jitter_us=200.0))
    )
    assert len(jittered.events) == len(exact.events)
    assert np.all(np.diff(jittered.events.t) >= 0)
    assert not np.array_equal(jittered.events.t, exact.events.t)


def test_sky_mask_marks_the_far_plane_at_the_top(short_sequence):
    seq = short_sequence
    sky, depth = seq.sky_masks, seq.depths
    assert 0.1 < sky.mean() < 0.6
    assert np.all(depth[sky] > 500) and np.all(depth[~sky] < 30)
    assert sky[:, 0].mean() > 0.9 and sky[:, -1].mean() == 0


def test_frames_agree_with_poses_depth_and_intrinsics(short_sequence):
    """Warp frame 0 into the last frame with the ground truth: the photos must line up."""
    seq = short_sequence
    h, w = seq.frames.shape[1:]
    rows, cols = np.mgrid[8 : h - 8 : 3, 8 : w - 8 : 3]
    xy0 = np.stack([cols.ravel(), rows.ravel()], axis=1).astype(np.float64)
    keep = ~seq.sky_masks[0][rows.ravel(), cols.ravel()]
    xy0 = xy0[keep]
    rot = seq.frame_poses.rotation_matrices
    pose0, pose1 = (rot[0], seq.frame_poses.position[0]), (rot[-1], seq.frame_poses.position[-1])
    xy1, z1 = project_with_depth(xy0, seq.depths[0], pose0, pose1, seq.intrinsics)
    c1, r1 = np.rint(xy1[:, 0]).astype(int), np.rint(xy1[:, 1]).astype(int)
    inside = (c1 >= 0) & (c1 < w) & (r1 >= 0) & (r1 < h)
    visible = inside.copy()
    visible[inside] = (
        np.abs(seq.depths[-1][r1[inside], c1[inside]] - z1[inside]) < 0.02 * z1[inside]
    )
    assert visible.mean() > 0.5
    moved = np.linalg.norm(xy1 - xy0, axis=1)[visible]
    assert np.median(moved) > 2.0  # the camera really moved
    src = seq.frames[0][xy0[visible, 1].astype(int), xy0[visible, 0].astype(int)].astype(float)
    dst = seq.frames[-1][r1[visible], c1[visible]].astype(float)
    unwarped = seq.frames[-1][xy0[visible, 1].astype(int), xy0[visible, 0].astype(int)]
    assert np.median(np.abs(src - dst)) < 6
    assert np.median(np.abs(src - dst)) < 0.5 * np.median(np.abs(src - unwarped))


def test_ecd_round_trip_reads_back_what_was_simulated(short_sequence, tmp_path):
    seq = short_sequence
    root = write_ecd_sequence(seq, tmp_path / "sim_000", chunk_events=10_000)
    ecd = ECDSequence(root, chunk_events=7_000)
    events = concatenate_events(ecd.iter_events())
    for field in ("t", "x", "y", "p"):
        np.testing.assert_array_equal(getattr(events, field), getattr(seq.events, field))
    np.testing.assert_array_equal(ecd.frame_t_us, seq.frame_t_us)
    for i in (0, ecd.num_frames - 1):
        np.testing.assert_array_equal(ecd.frame(i), seq.frames[i])
        np.testing.assert_array_equal(ecd.sky_mask(i), seq.sky_masks[i])
        np.testing.assert_array_equal(ecd.depth(i), seq.depths[i])
    gt = ecd.groundtruth
    np.testing.assert_array_equal(gt.t_us, seq.poses.t_us)
    np.testing.assert_allclose(gt.position, seq.poses.position, atol=1e-8)
    np.testing.assert_allclose(
        np.abs(np.sum(gt.quaternion * seq.poses.quaternion, 1)), 1, atol=1e-8
    )
    assert ecd.calibration == seq.intrinsics
    assert not list(root.glob("**/*.tmp"))  # atomic writes leave no temporaries


def test_scene_uses_real_photographs_and_a_sky_plane():
    scene = make_scene(0, num_boards=2)
    names = [p.name for p in scene.planes]
    assert sum(p.is_sky for p in scene.planes) == 1
    assert sum(n.startswith("board_") for n in names) == 2
    camera = load_texture("camera")
    assert camera.shape == (512, 512) and camera.dtype == np.float32
    assert 0.0 <= camera.min() and camera.max() <= 1.0 and camera.std() > 0.1


def _active_fraction(seq, window_us=100_000):
    """Share of pixels with an event in the last 100 ms of the sequence."""
    ev = seq.events
    last = ev.t >= ev.t[-1] - window_us
    active = np.zeros((seq.intrinsics.height, seq.intrinsics.width), bool)
    active[ev.y[last], ev.x[last]] = True
    return float(active.mean())


def test_a_sparse_scene_fires_on_a_fraction_of_the_pixels_a_dense_one_does():
    # issue 29: the training scenes need event-free regions, as the real recordings have
    scene = make_scene(5, sparse=True)
    boards = [p for p in scene.planes if p.name.startswith("board_")]
    plain = [p for p in scene.planes if not p.name.startswith("board_") and not p.is_sky]
    assert 1 <= len(boards) <= 2 and all(p.texture.std() > 0.05 for p in boards)
    assert plain and all(float(np.ptp(p.texture)) == 0.0 for p in plain)  # one grey each
    dense, sparse = (
        _active_fraction(
            simulate(SimulatorConfig(duration_s=0.3, seed=5, sparse=s, with_depth=False))
        )  # fmt: skip
        for s in (False, True)
    )
    assert 0.03 <= sparse <= 0.30 and sparse < 0.6 * dense, (dense, sparse)


def test_invalid_configuration_is_rejected():
    with pytest.raises(ValueError, match="SimulatorConfig.duration_s must be positive"):
        SimulatorConfig(duration_s=0)
    with pytest.raises(ValueError, match="render_rate_hz .* must be at least frame_rate_hz"):
        SimulatorConfig(render_rate_hz=10, frame_rate_hz=25)
    with pytest.raises(ValueError, match="EventModelConfig.threshold_pos must be positive"):
        EventModelConfig(threshold_pos=0)
    with pytest.raises(ValueError, match="frequency_range_hz"):
        TrajectoryConfig(frequency_range_hz=(2.0, 1.0))
    with pytest.raises(TypeError, match="config must be a SimulatorConfig"):
        simulate({"seed": 1})
    with pytest.raises(ValueError, match="not an image of skimage.data"):
        load_texture("no_such_photo")


def test_simulator_renders_an_eds_sized_sensor():
    # cv2.remap limits map sides to < 32767; 480x640 has 307,200 pixels per texture lookup.
    from neurofeat.data import SimulatorConfig as Config
    from neurofeat.data import simulate as run

    seq = run(Config(width=640, height=480, duration_s=0.004, seed=1, with_depth=False))
    assert seq.frames.shape[1:] == (480, 640)
    assert 0 < seq.frames.mean() < 255
