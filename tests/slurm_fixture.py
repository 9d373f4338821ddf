"""The `slurm_cluster` pytest fixture: one local Slurm cluster per test session.

tests/conftest.py registers it for every test. Tests that use it skip, with the reason, when Slurm
cannot run here; the Makefile installs the packages (scripts/install-system-deps.sh) first.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from slurm_cluster import LocalSlurm


@pytest.fixture(scope="session")
def slurm_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalSlurm]:
    reason = LocalSlurm.unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    with LocalSlurm(tmp_path_factory.mktemp("slurm")) as cluster:
        yield cluster
