import pytest

from depthstream.config import ConfigError, load_config, parse_override, save_config


def test_defaults_are_the_papers():
    cfg = load_config()
    assert cfg.optim.lr == 1e-4 and cfg.optim.lr_decay == 0.96
    assert cfg.objective.smoothness_weight == 1e-3
    assert (cfg.data.augment.brightness, cfg.data.augment.hue) == (0.2, 0.1)
    assert (cfg.model.min_depth, cfg.model.max_depth) == (0.1, 100.0)


def test_overrides_nested_and_typed():
    cfg = load_config(None, ["optim.lr=2e-4", "data.frame_offsets=[0,-1,1]", "train.amp=true", "model.bottleneck_args={k: 3}"])
    assert cfg.optim.lr == pytest.approx(2e-4)
    assert cfg.data.frame_offsets == [0, -1, 1]
    assert cfg.train.amp is True
    assert cfg.model.bottleneck_args == {"k": 3}
    assert parse_override("a.b=1") == {"a": {"b": 1}}


@pytest.mark.parametrize(
    "override, words",
    [
        ("optim.lrr=1", "unknown config key 'optim.lrr'"),
        ("train.epochs=ten", "'train.epochs' must be an integer"),
        ("train.amp=3", "'train.amp' has the wrong type"),
        ("eval.crop=middle", "'eval.crop' is 'middle'"),
        ("data.height=100", "'data.height' must be a positive multiple of 32"),
        ("noequals", "must look like key=value"),
    ],
)
def test_bad_values_are_one_sentence_naming_the_field(override, words):
    with pytest.raises(ConfigError) as err:
        load_config(None, [override])
    assert words in str(err.value)
    assert "\n" not in str(err.value)


def test_yaml_base_and_round_trip(tmp_path):
    (tmp_path / "base.yaml").write_text("train:\n  epochs: 3\noptim:\n  lr: 1e-3\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ntrain:\n  batch_size: 2\n")
    cfg = load_config(tmp_path / "child.yaml")
    assert (cfg.train.epochs, cfg.train.batch_size, cfg.optim.lr) == (3, 2, 1e-3)
    save_config(cfg, tmp_path / "resolved.yaml")
    assert load_config(tmp_path / "resolved.yaml") == cfg


def test_missing_file_named():
    with pytest.raises(ConfigError, match="does-not-exist.yaml"):
        load_config("does-not-exist.yaml")


def test_repository_configs_load():
    from pathlib import Path

    for path in sorted((Path(__file__).parents[1] / "configs").glob("*.yaml")):
        load_config(path)
