"""Task and algorithm sections, renamed keys, and the shared flags (lookout.flags)."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from lookout import config as C
from lookout.flags import add_config_args, add_shortcut, forward_argv, overrides_from_args, parse_config


def test_sections_selected_by_task_and_algorithm():
    cfg = C.load(None, ["env.task=vision_line"], environ={})
    assert cfg.learner.algorithm == "tabular_q"
    assert C.selected_sections(cfg) == ("nav", "vision", "tabular")
    cfg = C.load(None, ["env.task=seek", "learner.algorithm=trimmed"], environ={})
    assert C.selected_sections(cfg) == ("seek", "trimmed")
    assert C.selected_sections(C.load(None, ["env.task=mod:fn"], environ={})) == ()
    for sections in [*C.TASK_SECTIONS.values(), *C.ALGORITHM_SECTIONS.values()]:
        assert set(sections) <= set(C.SECTIONS)


def test_renamed_keys_are_errors_in_flags_and_env_and_migrate_in_files(tmp_path):
    for new in C.RENAMED.values():
        section, name = new.split(".")
        assert name in {f.name for f in dataclasses.fields(getattr(C.Config(), section))}, new
    with pytest.raises(C.ConfigError, match="'env.vision_recognizer' is now 'vision.recognizer'"):
        C.load(None, ["env.vision_recognizer=x.npz"], environ={})
    with pytest.raises(C.ConfigError, match="is now 'tabular.lr'"):
        C.load(None, [], environ={"LOOKOUT_LEARNER__TABULAR_LR": "0.1"})
    # a config.yaml written before the split (every field of the old sections is there)
    old = {
        "env": {
            "task": "line_tracking",
            "episode_steps": 24,
            "nav_episode_steps": 0,
            "layout": "eval",
            "vision_width": 64,
            "pan_step_deg": 5.0,
        },
        "learner": {"trimmed_candidates": 3, "tabular_lr_final": 0.01},
        "victim": {"trimmed_mix": True},
    }
    path = tmp_path / "config.yaml"
    path.write_text(__import__("yaml").safe_dump(old))
    cfg = C.load(path, environ={})
    assert (cfg.env.episode_steps, cfg.nav.layout, cfg.vision.width, cfg.seek.pan_step_deg) == (0, "eval", 64, 5.0)
    assert (cfg.trimmed.candidates, cfg.tabular.lr_final, cfg.guided.trimmed_mix) == (3, 0.01, True)
    old["env"].update(task="seek", nav_episode_steps=50)  # seek kept its own episode_steps
    assert C.from_dict(old).env.episode_steps == 24
    assert C.from_dict({"env": {"task": "vision_line", "nav_episode_steps": 50}}).env.episode_steps == 50


def test_new_sections_through_env_vars_and_set():
    cfg = C.load(
        None,
        ["vision.line_states=9", "trimmed.use_target=false"],
        environ={"LOOKOUT_NAV__LAYOUT": "eval", "LOOKOUT_SEEK__DISTRACTORS": "4"},
    )
    assert (cfg.vision.line_states, cfg.trimmed.use_target, cfg.nav.layout, cfg.seek.distractors) == (
        9,
        False,
        "eval",
        4,
    )
    assert C.from_dict(cfg.to_dict()) == cfg


def test_doc_lists_every_section_and_field():
    text = C.describe()
    for sec in dataclasses.fields(C.Config):
        assert f"\n{sec.name}:  # " in text
        for f in dataclasses.fields(sec.default_factory()):
            assert f"\n  {f.name}: " in text
    assert "vision_line -> nav+vision" in text and "guided_q -> guided+trimmed" in text


def test_shared_flags_robot_id_command_shortcuts_and_string_values(monkeypatch):
    for k in [k for k in __import__("os").environ if k.startswith("LOOKOUT_")]:
        monkeypatch.delenv(k)
    args, cfg = parse_config(
        "x",
        ["--robot-id", "007", "--seed", "5", "--set", "env.task=seek", "--can-channel", "vcan3", "--resume"],
        lambda p: add_shortcut(p, "--can-channel", "bridge.can_channel"),
    )
    assert (cfg.robot.robot_id, cfg.run.seed, cfg.env.task, cfg.bridge.can_channel, cfg.run.resume) == (
        "007",
        5,
        "seek",
        "vcan3",
        True,
    )
    assert overrides_from_args(args) == [
        "env.task=seek",
        "run.seed=5",
        "robot.robot_id=007",
        "bridge.can_channel=vcan3",
        "run.resume=true",
    ]
    p = argparse.ArgumentParser()
    add_config_args(p)
    fwd = forward_argv(p.parse_args(["--config", "c.yaml", "--task", "seek", "--set", "run.rerun=false"]))
    assert fwd == ["--config", "c.yaml", "--set", "run.rerun=false", "--set", "env.task=seek"]
