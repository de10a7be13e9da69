import numpy as np
import pytest

from dvbase.data import Trial, TrialSet, make_windows


def trial(T, tid, user="A", offset=0.0):
    k = np.arange(T * 2, dtype=float).reshape(T, 2) + offset
    return Trial(tid, user, 10.0, k, ["a", "b"], k[:, :1] * 10, ["x1"], np.arange(T) % 4,
                 events=(np.arange(T)[:, None] % 2), event_names=["e"],
                 frame_index=np.arange(T) * 3, features={"f": np.arange(T * 3.0).reshape(T, 3) + offset})


@pytest.fixture
def ts():
    return TrialSet([trial(50, "t0"), trial(7, "short"), trial(40, "t1", offset=1000.0)],
                    state_names="abcd")


def test_windows_match_brute_force(ts):
    w = make_windows(ts, t_obs=5, horizon=3, stride=2)
    i = 0
    for k, tr in enumerate(ts):
        for t in range(4, len(tr) - 3, 2):
            assert w.trial_index[i] == k and w.t[i] == t
            np.testing.assert_array_equal(w.kinematics[i], tr.kinematics[t - 4:t + 1])
            np.testing.assert_array_equal(w.targets[i], tr.targets[t - 4:t + 1])
            np.testing.assert_array_equal(w.future_targets[i], tr.targets[t + 1:t + 4])
            np.testing.assert_array_equal(w.states[i], tr.states[t - 4:t + 1])
            np.testing.assert_array_equal(w.future_states[i], tr.states[t + 1:t + 4])
            np.testing.assert_array_equal(w.events[i], tr.events[t - 4:t + 1])
            np.testing.assert_array_equal(w.frame_index[i], tr.frame_index[t - 4:t + 1])
            np.testing.assert_array_equal(w.features("f")[i], tr.features["f"][t - 4:t + 1])
            i += 1
    assert i == len(w)
    assert w.kinematics.shape == (len(w), 5, 2) and w.future_targets.shape == (len(w), 3, 1)


def test_single_trial_windows_are_views(ts):
    w = make_windows(ts[0], t_obs=20, horizon=20)
    flat = w._flat_field("kinematics")
    assert np.shares_memory(w.kinematics, flat)
    assert np.shares_memory(w.future_targets, w._flat_field("targets"))
    assert not w.kinematics.flags.writeable
    # a strided subset of one trial is still a view
    assert np.shares_memory(w.subset(slice(0, None, 3)).kinematics, flat)


def test_short_trials_give_no_windows_and_subset(ts):
    w = make_windows(ts, t_obs=5, horizon=3)
    assert 1 not in set(w.trial_index)  # 7 rows < 5 + 3
    sub = w.subset(np.array([0, 50]))
    np.testing.assert_array_equal(sub.kinematics, w.kinematics[[0, 50]])
    assert sum(len(b) for b in w.batches(16)) == len(w)
    assert w.with_horizon(2).future_targets.shape[1] == 2


def test_past_is_cut_at_t(ts):
    w = make_windows(ts, t_obs=5, horizon=3)
    p = w.past(10)
    assert len(p) == w.t[10] + 1
    np.testing.assert_array_equal(p.kinematics[-5:], w.kinematics[10])


def test_by_trial_cuts_each_trial_after_the_last_row_its_windows_observe(ts):
    w = make_windows(ts, t_obs=5, horizon=3, stride=4)
    w = w.subset(np.flatnonzero((w.trial_index == 2) | (w.t < 30))[::-1])  # windows out of order
    seen = np.zeros(len(w), dtype=int)
    for sel, past in w.by_trial():
        k = int(w.trial_index[sel[0]])
        assert (w.trial_index[sel] == k).all() and (np.diff(sel) > 0).all()
        assert len(past) == w.t[sel].max() + 1 and past.trial_id == ts[k].trial_id
        np.testing.assert_array_equal(past.targets, ts[k].targets[:len(past)])
        seen[sel] += 1
    assert (seen == 1).all()
    # a trial whose last row a window observes is handed over whole
    full = make_windows(ts[0], t_obs=5, horizon=0)
    assert next(full.by_trial())[1] is full.trials[0]


def test_causal_windows_observe_the_same_rows_and_nothing_after(ts):
    w = make_windows(ts, t_obs=5, horizon=3, stride=3).subset(np.array([20, 2, 5, 12]))
    c = w.causal()
    assert c.horizon == 0 and c.future_targets.shape == (4, 0, 1)
    np.testing.assert_array_equal(c.t, w.t)
    for name in ("kinematics", "targets", "states", "events", "frame_index"):
        np.testing.assert_array_equal(getattr(c, name), getattr(w, name))
    np.testing.assert_array_equal(c.features("f"), w.features("f"))
    assert [len(tr) for tr in c.trials] == [w.t[w.trial_index == k].max() + 1 for k in np.unique(w.trial_index)]
    assert c.state_names == w.state_names and c.target_names == w.target_names


def test_bad_window_arguments(ts):
    for kw in ({"t_obs": 0}, {"horizon": -1}, {"stride": 0}):
        with pytest.raises(ValueError):
            make_windows(ts, **kw)
