import numpy as np
import pytest

from dvbase.data import load_jigsaws
from dvbase.data.synthetic import EVENT_NAMES, STATE_NAMES, make_synthetic, project, simulate, write_synthetic


def test_seeded_and_shaped(small_synthetic):
    again = __import__("dvbase.data.synthetic", fromlist=["x"]).make_synthetic(
        n_users=3, trials_per_user=1, seed=1, cycles=(1, 2), image_size=64)
    assert small_synthetic.fingerprint() == again.fingerprint()
    other = make_synthetic(n_users=3, trials_per_user=1, seed=2, cycles=(1, 2), video=False)
    assert other.fingerprint() != small_synthetic.fingerprint()
    tr = small_synthetic[0]
    assert small_synthetic.state_names == STATE_NAMES and tr.event_names == EVENT_NAMES
    assert tr.kinematics.shape[1] == 20 and tr.targets.shape[1] == 6 and tr.rate_hz == 10.0
    assert tr.video.read(0).shape == (64, 64, 3)
    assert tr.meta["tooltip_px"].shape == (tr.video.n_frames, 4)


def _segments(states):
    s = states[states >= 0]
    return s[np.r_[True, s[1:] != s[:-1]]]


def test_structure_a_first_order_chain_cannot_capture(synthetic_4users):
    # what follows a pull (G5 = 4) depends on the throws done: hand back (G6) until the last
    nexts = {}
    for tr in synthetic_4users:
        seg = _segments(tr.states)
        seg = seg[seg != 7]  # pauses aside
        n_pull = int((seg == 4).sum())
        assert n_pull == tr.meta["n_cycles"]
        after = [seg[i + 1] for i in np.flatnonzero(seg[:-1] == 4)]
        assert after[:-1] == [5] * (n_pull - 1) and after[-1] == 6
        nexts.setdefault("x", []).extend(after)
    assert set(nexts["x"]) == {5, 6}


def test_durations_are_peaked_not_geometric(synthetic_4users):
    runs = []
    for tr in make_synthetic(n_users=8, trials_per_user=3, rate_hz=None, video=False, seed=3):
        s = tr.states
        change = np.flatnonzero(np.diff(s)) + 1
        b = np.r_[0, change, len(s)]
        runs += [(s[a], e - a) for a, e in zip(b[:-1], b[1:]) if s[a] == 2]
    d = np.array([r for _, r in runs], float)
    # a geometric duration has CV near 1; gamma(8) has CV ~ 0.35 (plus user speed spread)
    assert d.std() / d.mean() < 0.6


def test_users_differ(synthetic_4users):
    speed = {}
    for tr in synthetic_4users:
        v = np.linalg.norm(tr.kinematics[:, 3:6], axis=1)
        speed.setdefault(tr.user, []).append(np.mean(v))
    means = sorted(np.mean(v) for v in speed.values())
    assert means[-1] > 1.15 * means[0]


def test_events_tied_to_states(synthetic_4users):
    tr = synthetic_4users[0]
    clutch = tr.events[:, 0] == 1
    assert (tr.states[clutch] == 7).mean() > 0.95
    probe1 = tr.events[:, 3] == 1
    assert (tr.states[probe1] == 2).mean() > 0.95


def test_tooltips_match_projection(small_synthetic):
    tr = small_synthetic[0]
    src = tr.video
    np.testing.assert_allclose(src.tooltips(), project(src.scene.tips, 64).reshape(-1, 4))
    # the rendered tip is dark/metal, not tissue, near the ground-truth pixel
    f = src.read(100)
    u, v = np.round(src.tooltips()[100, :2]).astype(int)
    patch = f[max(0, v - 2):v + 3, max(0, u - 2):u + 3].astype(int)
    tissue = np.array([205, 120, 125])
    assert np.abs(patch - tissue).sum(axis=2).max() > 60


def test_cue_lead_changes_only_the_video():
    kw = dict(n_users=2, trials_per_user=1, seed=3)
    checked = 0
    for a, b in zip(simulate(cue_lead_s=0.0, **kw), simulate(cue_lead_s=1.0, **kw)):
        for field in ("raw", "states", "events"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        sa, sb = a.scene, b.scene
        # with a 1-s lead, a state's target marker is up 30 frames before the state starts
        # (when the state before it lasts that long); without, it appears with the state
        starts = np.flatnonzero(np.diff(a.states) != 0) + 1
        for prev, t0 in zip(starts[:-1], starts[1:]):
            for k in range(2):
                if sa.cue_visible[t0, k] and t0 - prev >= 30 and not np.array_equal(sa.cues[t0 - 1, k], sa.cues[t0, k]):
                    assert sb.cue_visible[t0 - 30:t0, k].all()
                    assert (sb.cues[t0 - 30:t0, k] == sa.cues[t0, k]).all()
                    checked += 1
        assert (sb.cue_visible >= sa.cue_visible).all()
    assert checked > 10
    lead = make_synthetic(cue_lead_s=1.0, image_size=48, **kw)
    assert lead[0].video.fingerprint() != make_synthetic(image_size=48, **kw)[0].video.fingerprint()


def test_velocities_are_causal():
    # a velocity is the backward difference: it never carries a later position
    tr = make_synthetic(n_users=1, trials_per_user=1, rate_hz=None, video=False, seed=4)[0]
    v = tr.kinematics[:, 3:6]
    np.testing.assert_allclose(v[1:], np.diff(tr.targets[:, :3], axis=0) * 30.0, atol=1e-6)


def test_synth_round_trip_through_jigsaws_loader(tmp_path):
    kw = dict(n_users=2, trials_per_user=1, seed=7, image_size=48, cycles=(1, 2))
    root = write_synthetic(tmp_path, **kw)
    loaded = load_jigsaws(root, task="Synthetic")
    direct = make_synthetic(**kw)
    assert loaded.state_names == direct.state_names
    assert [t.trial_id for t in loaded] == [t.trial_id for t in direct]
    for a, b in zip(loaded, direct):
        for field in ("kinematics", "targets", "states", "events", "frame_index"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        np.testing.assert_array_equal(a.meta["tooltip_px"], b.meta["tooltip_px"])
        assert a.event_names == b.event_names and a.meta["skill"] == b.meta["skill"]
        assert a.video.n_frames == b.video.n_frames
        # MJPG is lossy: the frames agree on average
        fa, fb = a.video.read(30), b.video.read(30)
        assert np.abs(fa.astype(int) - fb.astype(int)).mean() < 12


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_users"):
        make_synthetic(n_users=9)
    with pytest.raises(ValueError, match="cycles"):
        make_synthetic(cycles=(3, 2))
    with pytest.raises(ValueError, match="cue_lead_s"):
        make_synthetic(cue_lead_s=-1.0)
