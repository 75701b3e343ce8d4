"""``mdc-train --engine``: the choice of engine and its bad input, checked without Ray (mdc_training.cli)."""

from __future__ import annotations

import pytest
import yaml

from mdc_training import cli


def test_an_unknown_engine_is_one_line_naming_the_choices():
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--engine", "tianshou", "--timesteps", "10"])
    message = str(exit_info.value.code)
    assert message == "mdc-train: --engine must be one of sb3, rllib, got 'tianshou'"


def test_engine_rllib_without_ray_is_one_line_naming_the_rllib_extra(monkeypatch):
    monkeypatch.setattr(cli, "RLLIB_EXTRA_MODULES", ("no_such_module_for_this_test",))
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--engine", "rllib"])
    message = str(exit_info.value.code)
    assert "\n" not in message and "no_such_module_for_this_test not installed" in message
    assert "pip install 'mdc-env[rllib]'" in message


def test_resume_takes_the_engine_recorded_in_the_run(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yml").write_text(yaml.safe_dump({"engine": "rllib", "algo": "ppo"}, sort_keys=False))
    assert cli.requested_engine(["--resume", str(run)]) == "rllib"
    (run / "config.yml").write_text(yaml.safe_dump({"algo": "ppo"}))  # runs from before --engine
    assert cli.requested_engine(["--resume", str(run)]) == "sb3"
    assert cli.requested_engine(["--scenario", "random_reach"]) == "sb3"


def test_address_with_the_sb3_engine_is_refused_in_one_line():
    train = pytest.importorskip("mdc_training.train")
    with pytest.raises(SystemExit) as exit_info:
        train.main(["--address", "10.0.0.1:6379", "--timesteps", "10"])
    assert str(exit_info.value.code) == "mdc-train: --address joins a Ray cluster, which only --engine rllib uses"


def test_sb3_options_with_the_rllib_engine_are_refused_in_one_line(tmp_path):
    pytest.importorskip("mdc_training.train")
    from mdc_training import rllib_engine

    with pytest.raises(SystemExit) as exit_info:
        rllib_engine.main(["--engine", "rllib", "--vec", "batched", "--log-folder", str(tmp_path)])
    assert str(exit_info.value.code) == "mdc-train --engine rllib: --vec: not used by this engine (SB3 options)"
    with pytest.raises(SystemExit, match=r"policies must be one of shared, per_position, got 'per_arm'"):
        rllib_engine.main(["--engine", "rllib", "--params", "policies=per_arm", "--log-folder", str(tmp_path)])
    assert list(tmp_path.iterdir()) == []


# -- joining a cluster with Ray's token authentication (decided before Ray is imported) -------------------
ADDRESS = "127.0.0.1:6379"


def _home_with_token(tmp_path, token: str = "0123abcd" * 8):
    home = tmp_path / "home"
    (home / ".ray").mkdir(parents=True)
    (home / ".ray" / "auth_token").write_text(token)
    return home


def test_a_token_in_rays_default_file_turns_token_authentication_on_for_an_explicit_address(tmp_path):
    from mdc_training.rllib_engine import client_auth

    environ: dict[str, str] = {}
    auth = client_auth(ADDRESS, environ, _home_with_token(tmp_path))
    assert environ == {"RAY_AUTH_MODE": "token"}
    assert (auth.mode, auth.source) == ("token", "~/.ray/auth_token")


def test_the_token_is_looked_for_in_rays_order_of_precedence(tmp_path):
    from mdc_training.rllib_engine import client_auth

    home = _home_with_token(tmp_path)
    assert client_auth(ADDRESS, {"RAY_AUTH_TOKEN": "x", "RAY_AUTH_TOKEN_PATH": "/t"}, home).source == "RAY_AUTH_TOKEN"
    assert client_auth(ADDRESS, {"RAY_AUTH_TOKEN_PATH": "/t"}, home).source == "RAY_AUTH_TOKEN_PATH=/t"
    assert client_auth(ADDRESS, {}, tmp_path / "nobody").source is None


def test_a_mode_the_user_set_is_kept_and_no_token_leaves_rays_default(tmp_path):
    from mdc_training.rllib_engine import client_auth

    environ = {"RAY_AUTH_MODE": "disabled"}
    assert client_auth(ADDRESS, environ, _home_with_token(tmp_path)).mode == "disabled"
    assert environ == {"RAY_AUTH_MODE": "disabled"}
    environ = {}
    assert client_auth(ADDRESS, environ, tmp_path / "nobody").mode is None and environ == {}


def test_token_mode_without_any_token_is_one_line_saying_where_to_put_one(tmp_path):
    from mdc_training.rllib_engine import client_auth

    with pytest.raises(SystemExit) as exit_info:
        client_auth(ADDRESS, {"RAY_AUTH_MODE": "token"}, tmp_path / "nobody")
    message = str(exit_info.value.code)
    assert "\n" not in message and "~/.ray/auth_token" in message and "ray get-auth-token" in message


@pytest.mark.parametrize(
    ("mode", "source", "fix"),
    [
        ("token", "~/.ray/auth_token", "put the head's token"),
        ("disabled", None, "RAY_AUTH_MODE=disabled turns off here; unset it"),
        (None, None, "copy the head's ~/.ray/auth_token here"),
    ],
)
def test_a_refused_authentication_is_one_line_with_its_fix(mode, source, fix):
    from mdc_training.rllib_engine import ClientAuth

    line = ClientAuth(mode, source).failure(ADDRESS)
    assert "\n" not in line and "refused this client's authentication" in line and fix in line


def test_rays_note_on_env_runner_restarts_is_dropped_and_the_rest_of_stderr_passes_in_order(capfd):
    import os

    from mdc_training.rllib_engine import _ray_notes_dropped

    note = "[E core_worker.cc:2465] Actor 'MultiAgentEnvRunner' has constructor arguments in the object store and max_restarts > 0.\n"
    with _ray_notes_dropped():
        os.write(2, b"a C library's error\n")
        os.write(2, note.encode())
        os.write(2, b"another line\n")
    assert capfd.readouterr().err == "a C library's error\nanother line\n"
