"""train.py's configuration: every flag comes from TrainConfig with its default."""

from __future__ import annotations


def test_every_train_flag_comes_from_the_config_with_its_default() -> None:
    """train.py's flags are generated from TrainConfig: one per scalar field, each with a help
    text that ends with its default (most had none when the flags were written by hand)."""
    import argparse
    import dataclasses

    from agents.training.config import TrainConfig, add_config_flags

    ap = argparse.ArgumentParser()
    add_config_flags(ap)
    actions = [a for a in ap._actions if a.dest != "help"]
    scalar = [f for f in dataclasses.fields(TrainConfig) if not f.type.startswith("dict")]
    assert [a.dest for a in actions] == [f.name for f in scalar]
    for action, f in zip(actions, scalar, strict=True):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if default is None and "unset:" in action.help:  # says what unset means instead
            continue
        assert action.help.endswith(f"(default: {default!s})"), (f.name, action.help)
