"""vantage_shared.config_cli: argparse flags generated from a pydantic config."""

import argparse
from typing import Annotated, Literal

import pytest
from pydantic import Field, PositiveInt

from vantage_shared.config_cli import Cli, ConfigFlags
from vantage_shared.configfile import ConfigError, StrictModel


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.split("x"))
    except ValueError:
        raise ValueError(f"--size must be HxW, got {text!r}") from None
    return h, w


class Demo(StrictModel):
    data: str = Field(description="input folder")
    epochs: int = Field(3, ge=1, description="passes")
    lr: float = Field(2e-3, gt=0, description="learning rate")
    flip: bool = Field(True, description="flip images")
    verbose: bool = Field(False, description="say more")
    mode: Literal["fit", "torchvision"] = Field("fit", description="how")
    widths: tuple[PositiveInt, PositiveInt, PositiveInt] = Field((16, 32, 48),
                                                                 description="channels")
    seeds: tuple[int, ...] = Field((3,), description="held-out worlds")
    names: list[str] = Field(["a"], description="names")
    init: str | None = Field(None, description="warm start")
    limit: Annotated[int | None, Cli(flag="--max-n", metavar="N")] = Field(
        None, ge=1, description="at most N")
    threshold: Annotated[float, Cli(choices=(0.7, 0.9))] = Field(0.9, description="p")
    size: Annotated[tuple[int, int] | None, Cli(metavar="HxW", parse=_size,
                                                text=lambda hw: f"{hw[0]}x{hw[1]}")] = Field(
        (120, 210), description="resize to")
    share: float = Field(0.5, description="100 % is all")


FLAGS = ConfigFlags(Demo)


def parse(*argv, flags=FLAGS):
    parser = argparse.ArgumentParser()
    flags.add_to(parser)
    return parser.parse_args(list(argv))


def test_defaults_come_from_the_fields():
    cfg = FLAGS.build(parse("--data", "d"))
    assert cfg == Demo(data="d")
    assert cfg.widths == (16, 32, 48) and cfg.seeds == (3,) and cfg.size == (120, 210)
    assert cfg.flip is True and cfg.verbose is False and cfg.limit is None


def test_every_kind_of_value_is_parsed_to_its_type():
    cfg = FLAGS.build(parse("--data", "d", "--epochs", "7", "--lr", "0.5", "--no-flip",
                            "--verbose", "--mode", "torchvision", "--widths", "8", "8", "9",
                            "--seeds", "1", "2", "3", "--names", "x", "y", "--init", "w.pt",
                            "--max-n", "4", "--threshold", "0.7", "--size", "96x160"))
    assert (cfg.epochs, cfg.lr, cfg.flip, cfg.verbose, cfg.mode) == (7, 0.5, False, True,
                                                                     "torchvision")
    assert cfg.widths == (8, 8, 9) and cfg.seeds == (1, 2, 3) and cfg.names == ["x", "y"]
    assert (cfg.init, cfg.limit, cfg.threshold, cfg.size) == ("w.pt", 4, 0.7, (96, 160))


def test_a_list_flag_is_a_list_of_values_not_a_string():
    args = parse("--data", "d", "--seeds", "12")
    assert args.seeds == [12]
    assert FLAGS.build(args).seeds == (12,)
    assert parse("--data", "d", "--names", "ab").names == ["ab"]


def test_argparse_refuses_what_it_cannot_convert(capsys):
    for argv, says in ((["--mode", "other"], "invalid choice: 'other'"),
                       (["--threshold", "0.8"], "invalid choice: 0.8"),
                       (["--epochs", "x"], "invalid int value: 'x'"),
                       (["--widths", "1", "2"], "expected 3 arguments"),
                       ([], "the following arguments are required: --data")):
        with pytest.raises(SystemExit) as stop:
            parse(*(["--data", "d"] if argv else []), *argv)
        assert stop.value.code == 2
        assert says in capsys.readouterr().err, argv


def test_the_model_checks_the_values():
    with pytest.raises(ConfigError, match="command line: epochs: Input should be greater "
                                          "than or equal to 1"):
        FLAGS.build(parse("--data", "d", "--epochs", "0"))
    with pytest.raises(ConfigError, match=r"widths\[1\]: Input should be greater than 0"):
        FLAGS.build(parse("--data", "d", "--widths", "4", "0", "4"))
    with pytest.raises(ConfigError, match="limit"):
        FLAGS.build(parse("--data", "d", "--max-n", "0"))
    with pytest.raises(ValueError, match="--size must be HxW, got '9'"):
        FLAGS.build(parse("--data", "d", "--size", "9"))


def test_help_has_the_description_and_the_default():
    parser = argparse.ArgumentParser()
    FLAGS.add_to(parser)
    text = " ".join(parser.format_help().split())
    for shown in ("passes (default 3)", "learning rate (default 0.002)", "flip images "
                  "(default on)", "channels (default 16 32 48)", "resize to (default 120x210)",
                  "--max-n N", "--size HxW", "--no-flip", "100 % is all (default 0.5)",
                  "warm start --max-n"):
        assert shown in text, shown
    assert "say more (default" not in text  # a store_true flag's default goes without saying
    assert "(default: True)" not in text  # argparse's own suffix, not a second default


def test_only_exclude_and_dest_names():
    flags = ConfigFlags(Demo, only=("epochs", "limit"))
    assert flags.names == ["epochs", "limit"]
    args = parse("--max-n", "2", flags=flags)
    assert args.limit == 2 and not hasattr(args, "data")
    assert flags.values(args) == {"epochs": 3, "limit": 2}
    assert ConfigFlags(Demo, exclude=("flip", "size")).names == [
        "data", "epochs", "lr", "verbose", "mode", "widths", "seeds", "names", "init", "limit",
        "threshold", "share"]
    with pytest.raises(ValueError, match="no fields"):
        ConfigFlags(Demo, only=("epoch",))


def test_overrides_pass_only_the_flags_given(tmp_path):
    flags = ConfigFlags(Demo, overrides="the file's", only=("epochs", "flip", "seeds"))
    assert flags.values(parse(flags=flags)) == {}
    assert flags.values(parse("--no-flip", flags=flags)) == {"flip": False}
    yaml = tmp_path / "demo.yaml"
    yaml.write_text("data: d\nepochs: 9\nseeds: [5, 6]\n")
    cfg = flags.build(parse("--seeds", "7", flags=flags), file=yaml)
    assert (cfg.epochs, cfg.seeds, cfg.flip) == (9, (7,), True)
    assert flags.build(parse(flags=flags), data="x").epochs == 3  # no file: the defaults
    parser = argparse.ArgumentParser()
    flags.add_to(parser)
    assert "passes (default: the file's, else 3)" in " ".join(parser.format_help().split())


def test_a_field_with_no_flag_form_is_named():
    class Nested(StrictModel):
        table: dict[str, int] = {}
        n: int = 1

    with pytest.raises(TypeError, match="table"):
        ConfigFlags(Nested)
    assert ConfigFlags(Nested, exclude=("table",)).names == ["n"]


def test_the_shipped_trainers_keep_their_flags_and_defaults():
    """The commands built on ConfigFlags: their flags still give the configs'
    defaults, and the flags users know are there."""
    from perception.training import train_detector, train_nav, train_refiner

    for module, flags, argv, expect in (
            (train_detector, train_detector.TRAIN_FLAGS, ["--data", "d"],
             train_detector.TrainConfig(data="d")),
            (train_refiner, train_refiner.REFINER_FLAGS, ["--data", "d"],
             train_refiner.RefinerTrainConfig(data="d")),
            (train_nav, train_nav.NAV_FLAGS, [], train_nav.NavTrainConfig())):
        parser = argparse.ArgumentParser()
        module.setup(parser)
        assert flags.build(parser.parse_args(argv)) == expect
    known = {"--data", "--out", "--epochs", "--batch-size", "--lr", "--seed", "--init",
             "--calibration", "--anchors", "--n-anchors", "--top-down", "--no-top-down",
             "--fine-width", "--widths", "--extra-width", "--match-topk", "--crowd", "--zoom",
             "--zoom-min-scale", "--cls-loss", "--focal-gamma", "--near-weight", "--near-m",
             "--diou-weight", "--recalibrate", "--cache-mb", "--no-progress", "-h", "--help"}
    parser = argparse.ArgumentParser()
    train_detector.setup(parser)
    assert set(parser._option_string_actions) == known
    parser = argparse.ArgumentParser()
    train_nav.setup(parser)
    args = parser.parse_args(["--model", "classification", "--samples-per-target", "5",
                              "--internal-size", "full", "--crop", "120x200"])
    cfg = train_nav.NAV_FLAGS.build(args)
    assert cfg.out == "models/nav_classification.pt"  # the model's name, as before
    assert (cfg.max_samples_per_target, cfg.internal_hw, cfg.crop_hw) == (5, None, (120, 200))
