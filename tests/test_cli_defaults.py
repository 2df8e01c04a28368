"""CLI = API: ``feekf <verb>`` with no option runs the study's default configuration.

Each study's defaults (the presets included) live in its configuration dataclass;
system/cli.py reads them. A default copied into the command line, or one that differs, fails
here naming the verb and the option. The engine too: native in the configurations
(system.batch.DEFAULT_ENGINE) and so on the command line, as tests/test_campaign_engines.py
specifies; no exception.
"""

from __future__ import annotations

import dataclasses

import pytest

from system import cli
from system.campaign import CampaignConfig
from system.envelope import EnvelopeConfig
from system.reliability import CONDITIONS, ReliabilityConfig
from system.simulation import GateSystem
from system.sweep import SweepConfig

#: verb -> (the function of system/cli.py that builds its configuration, the configuration class)
STUDIES = {
    "campaign": (cli.campaign_config, CampaignConfig),
    "sweep": (cli.sweep_config, SweepConfig),
    "envelope": (cli.envelope_config, EnvelopeConfig),
    "reliability": (cli.reliability_config, ReliabilityConfig),
}


def _verb_parser(verb: str):
    subparsers = next(a for a in cli.parser()._actions if a.dest == "verb")
    return subparsers.choices[verb]


@pytest.mark.parametrize("verb", sorted(STUDIES))
def test_the_options_defaults_build_the_default_configuration(verb):
    build, config = STUDIES[verb]
    assert build(cli.parser().parse_args([verb])) == config()


@pytest.mark.parametrize("verb", sorted(STUDIES))
def test_no_option_holds_a_default_of_its_own(verb):
    """An option named as a field either has no default (None: not given) or the field's."""
    fields = {f.name: f for f in dataclasses.fields(STUDIES[verb][1])}
    defaults = STUDIES[verb][1]()
    for action in _verb_parser(verb)._actions:
        if action.dest in fields and action.default is not None:
            if isinstance(action.default, bool):  # --no-zones, --no-figures: store_false
                assert action.default == getattr(defaults, action.dest), (verb, action.dest)
            else:
                assert action.default == fields[action.dest].default, (verb, action.dest)


@pytest.mark.parametrize("config", [CampaignConfig, SweepConfig, ReliabilityConfig])
def test_every_study_runs_the_native_engine_by_default_as_its_command(config):
    from system.batch import DEFAULT_ENGINE

    assert DEFAULT_ENGINE == "native" and config().engine == DEFAULT_ENGINE
    assert not hasattr(cli, "CLI_ENGINE")


def test_simulate_runs_the_engine_gate_system_runs_by_default():
    import inspect

    engine = inspect.signature(GateSystem).parameters["engine"].default
    assert cli.parser().parse_args(["simulate"]).engine == engine


def test_reliability_with_conditions_runs_one_replicate_as_the_configuration_does():
    name = CONDITIONS[0].name
    args = cli.parser().parse_args(["reliability", "--conditions", name])
    assert cli.reliability_config(args) == ReliabilityConfig(conditions=(name,))
    assert ReliabilityConfig(conditions=(name,)).chains == 1


def test_sweep_preset_axes_live_beside_the_sweep_configuration():
    from system import sweep

    assert not hasattr(cli, "preset_axes")
    assert callable(sweep.preset_axes)
