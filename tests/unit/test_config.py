import pytest

from lookout import config


def test_defaults_validate_and_roundtrip(tmp_path):
    cfg = config.load()
    path = tmp_path / "c.yaml"
    cfg.save(path)
    again = config.load(path)
    assert again.to_dict() == cfg.to_dict()


def test_overrides_env_and_flags():
    cfg = config.load(
        None,
        ["actor.num_actors=3", "learner.lr=0.01", "run.rerun=false", "net.channels=[8, 8]"],
        environ={"LOOKOUT_LEARNER__BATCH_SIZE": "32", "LOOKOUT_RUN__NAME": "x1", "OTHER": "1"},
    )
    assert cfg.actor.num_actors == 3 and cfg.learner.lr == 0.01 and cfg.run.rerun is False
    assert cfg.learner.batch_size == 32 and cfg.run.name == "x1" and cfg.net.channels == (8, 8)


@pytest.mark.parametrize(
    "override, message",
    [
        ("actor.nope=1", "unknown config key"),
        ("nosection.x=1", "unknown config key"),
        ("actor.num_actors=two", "expected an integer"),
        ("learner.lr=fast", "expected a number"),
        ("run.rerun=maybe", "expected a boolean"),
        ("learner.gamma=1.5", "gamma"),
        ("transport.router_endpoint=localhost", "explicit endpoint"),
        ("interest.patch=5", "interest.patch must divide"),
        ("interest.write_rate=0", "interest.write_rate"),
        ("interest.level_cells=145", "interest.level_cells"),
        ("routes.scenario=town", "routes.scenario must be one of country, urban, urban_changed, urban_blocked"),
        ("routes.split=test", "routes.split"),
        ("routes.heading=back", "routes.heading"),
        ("routes.start=L3", "routes.start"),
        ("sdm.teach_shift_px=40", "sdm.teach_shift_px"),
        ("justtext", "section.field=value"),
    ],
)
def test_bad_values_are_clear_errors(override, message):
    with pytest.raises(config.ConfigError, match=message):
        config.load(None, [override])


def test_every_field_has_a_doc():
    text = config.describe()
    for line in text.splitlines():
        assert "#" in line and line.split("#", 1)[1].strip(), line


def test_default_task_is_victim_search_with_guided_q_following_the_planner():
    cfg = config.load(None, [], environ={})  # no LOOKOUT_* variables: what `lookout train` runs
    assert cfg.env.task == "victim_search" and cfg.learner.algorithm == "guided_q"
    assert cfg.actor.follow_expert_start == 1.0
    # the planner's share decays to 0 over 80% of each actor's part of the run
    assert cfg.actor.follow_expert_steps == int(0.8 * cfg.run.env_steps / cfg.actor.num_actors)


@pytest.mark.parametrize(
    "task, algorithm",
    [
        ("seek", "double_dqn"),
        ("line_tracking", "double_dqn"),
        ("vision_line", "tabular_q"),
        ("victim_search", "guided_q"),
    ],
)
def test_auto_algorithm_follows_the_task_and_explicit_choices_win(task, algorithm):
    cfg = config.load(None, [f"env.task={task}"], environ={})
    assert cfg.learner.algorithm == algorithm
    assert cfg.actor.follow_expert_start == (1.0 if algorithm == "guided_q" else 0.0)
    cfg = config.load(
        None, [f"env.task={task}", "learner.algorithm=trimmed", "actor.follow_expert_start=0.5"], environ={}
    )
    assert cfg.learner.algorithm == "trimmed" and cfg.actor.follow_expert_start == 0.5
    # a resolved config saved and loaded again stays what it was
    again = config.load(None, [], environ={"LOOKOUT_ENV__TASK": task, "LOOKOUT_LEARNER__ALGORITHM": "auto"})
    assert again.learner.algorithm == algorithm
