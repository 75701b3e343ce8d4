"""Shared fixtures: small, fast envs; every env made here is closed after the test."""

from __future__ import annotations

import pytest

import mdc_env


@pytest.fixture
def make_env():
    made = []

    def factory(**kwargs):
        env = mdc_env.parallel_env(**kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
