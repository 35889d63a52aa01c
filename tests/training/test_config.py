"""TrainConfig's flags: one per field, help texts from the field metadata, defaults round-trip, special cases."""
from __future__ import annotations

import argparse
import importlib.util
from dataclasses import fields
from pathlib import Path

import pytest

from torchsil.training.config import TrainConfig, add_config_arguments, config_from_args, parse_damping

REPO = Path(__file__).resolve().parents[2]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train")
    add_config_arguments(p)
    return p


def test_every_field_has_a_flag_and_a_help_text():
    p = parser()
    by_dest = {a.dest: a for a in p._actions}
    for f in fields(TrainConfig):
        assert f.metadata.get("help", "").strip(), f"field '{f.name}' has no help text"
        assert f.name in by_dest, f"field '{f.name}' has no flag"
        action = by_dest[f.name]
        assert "--" + f.name.replace("_", "-") in action.option_strings
        assert f.metadata["help"].replace("%", "%%") in action.help and "%(default)s" in action.help
    p.format_help()  # every help text formats (no stray %)


def test_defaults_parse_to_the_default_config():
    assert config_from_args(parser().parse_args([])) == TrainConfig()


def test_flags_set_fields():
    a = parser().parse_args(["--train", "a.bvh", "b.bvh", "--val", "v.bvh", "--views", "3", "--fps", "25",
                             "--nus", "1", "2.5", "--dampings", "learned", "0.25", "--no-normalised-kernels",
                             "--sweep-damping", "--dynamics-lams", "0.1", "1", "--val-window", "50",
                             "--val-azimuth-deg", "45", "--image-size", "64", "--out", "x"])
    cfg = config_from_args(a)
    assert cfg.train == ("a.bvh", "b.bvh") and cfg.val == "v.bvh" and cfg.out == "x"
    assert cfg.views == 3 and isinstance(cfg.views, int) and cfg.fps == 25.0 and isinstance(cfg.fps, float)
    assert cfg.nus == (1.0, 2.5) and cfg.dampings == ("learned", 0.25) and cfg.dynamics_lams == (0.1, 1.0)
    assert cfg.normalised_kernels is False and cfg.sweep_damping is True
    assert cfg.val_window == 50 and cfg.val_azimuth_deg == 45.0 and cfg.image_size == 64
    cfg.validate()


@pytest.mark.parametrize("bad", ["1.5", "-0.1", "lerned", "nan"])
def test_dampings_rejects_anything_but_learned_or_a_number_in_0_1(bad, capsys):
    with pytest.raises(SystemExit) as e:
        parser().parse_args(["--dampings", "0.5", bad])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--dampings" in err and "'learned' or a number in [0, 1]" in err and repr(bad) in err


def test_parse_damping():
    assert parse_damping("learned") == "learned"
    assert parse_damping("0") == 0.0 and parse_damping("1") == 1.0
    with pytest.raises(argparse.ArgumentTypeError):
        parse_damping("2")


def test_config_from_args_needs_the_config_flags():
    with pytest.raises(ValueError, match="add_config_arguments"):
        config_from_args(argparse.Namespace(views=2))
    with pytest.raises(TypeError, match="'args'"):
        config_from_args({"views": 2})
    with pytest.raises(TypeError, match="'parser'"):
        add_config_arguments("train")


def test_flags_on_a_subparser_keep_the_subcommand_flags_apart():
    root = argparse.ArgumentParser(prog="torchsil")
    sub = root.add_subparsers(dest="command", required=True)
    add_config_arguments(sub.add_parser("train"))
    a = root.parse_args(["train", "--views", "2"])
    assert a.command == "train" and config_from_args(a) == TrainConfig(views=2)


@pytest.mark.parametrize("changes, name", [({"views": 0}, "views"), ({"dampings": (2.0,)}, "dampings"),
                                           ({"train": ()}, "train"), ({"n_points": 3.5}, "n_points"),
                                           ({"view_sweep": 1.5}, "view_sweep"),
                                           ({"view_sweep_period_s": 0.0}, "view_sweep_period_s")])
def test_validate_names_the_field(changes, name):
    with pytest.raises((ValueError, TypeError), match=f"'{name}'"):
        TrainConfig(**changes).validate()


def test_train_script_uses_the_config_flags(capsys):
    spec = importlib.util.spec_from_file_location("train_script", REPO / "train.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main(["--dampings", "often"]) == 2  # a usage error is one line, exit status 2
    err = capsys.readouterr().err
    assert "--dampings" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as e:
        script.main(["--help"])
    assert e.value.code == 0
    help_text = capsys.readouterr().out
    for f in fields(TrainConfig):
        assert "--" + f.name.replace("_", "-") in help_text


def test_docstring_examples():
    import doctest

    import torchsil.runtime.stages as stages_module
    import torchsil.training.config as config_module

    for module in (config_module, stages_module):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__
