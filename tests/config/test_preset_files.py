"""Preset files and names from outside: links that loop, unknown keys, saving over a saved
preset, names that differ only in case, control characters, terminal escapes in names."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib

import pytest

from clmpc_app.config import presets
from clmpc_app.core.params import ParamError


@pytest.fixture
def user_dir(tmp_path, monkeypatch):
    folder = tmp_path / "user"
    monkeypatch.setenv("CLMPC_PRESET_DIR", str(folder))
    return folder


def test_a_preset_path_that_loops_is_named_a_loop_not_missing(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(ParamError, match=r"a\.toml' is a symbolic link that loops"):
        presets.load(str(a))
    dangling = tmp_path / "d.toml"
    dangling.symlink_to(tmp_path / "gone.toml")
    with pytest.raises(ParamError, match=r"is a symbolic link to .*gone\.toml', which does not"):
        presets.load(str(dangling))
    with pytest.raises(ParamError, match=r"c\.toml' does not exist"):
        presets.load(str(tmp_path / "c.toml"))


def test_an_unknown_key_names_the_file(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text("[switch]\neps_tl = 0.05\n")
    with pytest.raises(ParamError, match=rf"^{path}: unknown key 'switch.eps_tl'.*eps_tol"):
        presets.load(str(path))
    path.write_text("nme = 'x'\n")
    with pytest.raises(ParamError, match=rf"^{path}: unknown key 'nme'"):
        presets.load(str(path))


def test_saving_over_a_saved_preset_needs_overwrite(user_dir):
    p = presets.load("paper")
    first = presets.save_user(p.replace({"switch.eps_tol": 0.05}), "mine")
    with pytest.raises(ParamError, match=r"'mine' is saved already.*overwrite"):
        presets.save_user(p.replace({"switch.eps_tol": 0.07}), "mine")
    assert presets.load("mine")["switch.eps_tol"] == 0.05, "the refused save changed the file"
    assert presets.save_user(p.replace({"switch.eps_tol": 0.07}), "mine", overwrite=True) \
        == first
    assert presets.load("mine")["switch.eps_tol"] == 0.07


@pytest.mark.parametrize("name, why", [("Paper", "differs only in case from 'paper'"),
                                       ("PAPER", "differs only in case from 'paper'"),
                                       ("paper", "'paper' is a built-in preset")])
def test_names_of_built_ins_are_refused_whatever_their_case(name, why, user_dir):
    with pytest.raises(ParamError, match=why):
        presets.save_user(presets.load("paper"), name, overwrite=True)
    assert not user_dir.exists() or not list(user_dir.iterdir())


def test_a_name_that_differs_in_case_from_a_saved_one_is_refused(user_dir):
    presets.save_user(presets.load("paper"), "mine")
    with pytest.raises(ParamError, match="'Mine' differs only in case from the saved user"):
        presets.save_user(presets.load("paper"), "Mine", overwrite=True)
    assert [p.name for p in user_dir.iterdir()] == ["mine.toml"]


def test_a_description_with_control_characters_is_saved_and_reads_back(user_dir):
    text = "tab\there, bell\x07, escape\x1b[31m, del\x7f, \"quoted\" \\ back\nslash"
    params = presets.load("paper").replace({"description": text})
    path = presets.save_user(params, "odd")
    raw = path.read_text()
    assert "\x1b" not in raw and "\x07" not in raw and "\x7f" not in raw
    assert tomllib.loads(raw)["description"] == text
    assert presets.load("odd")["description"] == text


def test_clmpc_presets_prints_no_terminal_escapes(user_dir):
    user_dir.mkdir()
    evil = "\x1b]0;pwned\x07\x1b[2Jevil"
    (user_dir / f"{evil}.toml").write_text("")
    env = {**os.environ, "CLMPC_PRESET_DIR": str(user_dir)}
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "presets"], capture_output=True,
                          text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "\x1b" not in proc.stdout and "\x07" not in proc.stdout
    assert r"\x1b]0;pwned\x07\x1b[2Jevil" in proc.stdout
