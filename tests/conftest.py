"""Shared fixtures: small synthetic sets and the optional real JIGSAWS copy."""

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def jigsaws_root() -> Path | None:
    """A JIGSAWS Suturing copy: $DVBENCH_JIGSAWS, else ../shared/data beside the repo."""
    env = os.environ.get("DVBENCH_JIGSAWS")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data" / "JIGSAWS" / "Suturing")
    for c in candidates:
        if (c / "kinematics" / "AllGestures").is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def jigsaws_path():
    root = jigsaws_root()
    if root is None:
        pytest.skip("no JIGSAWS copy (set DVBENCH_JIGSAWS to a Suturing folder)")
    return root


@pytest.fixture(scope="session")
def small_synthetic():
    """3 users x 1 trial, 10 Hz, 64 px video: fast for unit tests."""
    from dvbase.data.synthetic import make_synthetic

    return make_synthetic(n_users=3, trials_per_user=1, seed=1, cycles=(1, 2), image_size=64)


@pytest.fixture(scope="session")
def synthetic_4users():
    from dvbase.data.synthetic import make_synthetic

    return make_synthetic(n_users=4, trials_per_user=2, seed=2, cycles=(2, 3), video=False)


@pytest.fixture
def small_config(tmp_path):
    """Path of a TOML config of the suite tests' small synthetic set (``test_suite_fakes.SMALL_CONFIG``)."""
    from test_suite_fakes import SMALL_CONFIG

    path = tmp_path / "small.toml"
    path.write_text(SMALL_CONFIG)
    return str(path)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
