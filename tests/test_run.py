"""The one path through the core: the scenario-to-run bridge (symform.run), the options registry, structured problems."""
from __future__ import annotations

import numpy as np
import pytest

from symform import options, scenario
from symform.errors import IntegrationError, ParameterError, ProblemList, ScenarioError
from symform.law import LawConfig
from symform.layout import AXES, Block, FormationLayout, Segments
from symform.simulate import simulate

TINY = scenario.paper().with_sim(horizon=0.004, sample_every=10).with_(theta0=np.full((4, 3), 0.05))


def test_scenario_run_is_simulate_with_every_setting_of_the_scenario():
    """The bridge passes dt, horizon, sample_every, method and envelope: the same run, bit for bit."""
    sc = TINY.with_sim(method="euler", envelope={"theta": 1.0})
    f = sc.formation("SIDO")
    s = sc.sim
    by_hand = simulate(f, f.initial_state(sc.theta0, sc.omega0), dt=s.dt, horizon=s.horizon,
                       sample_every=s.sample_every, method=s.method, envelope=s.envelope, backend="vm")
    bridged = sc.run("SIDO", backend="vm")
    for name in ("x", "signals", "aggregates"):       # the same CasADi function: exactly equal
        assert np.array_equal(getattr(by_hand, name), getattr(bridged, name)), name
    assert bridged.meta["method"] == "euler" and bridged.meta["envelope"] == {"theta": 1.0}
    assert bridged.meta["scenario"] == sc.name


def test_the_envelope_reaches_the_run():
    """A scenario envelope the initial attitudes already exceed: refused, so it was passed on."""
    with pytest.raises(ParameterError, match="inside the envelope"):
        TINY.with_sim(envelope={"theta": 0.01}).run("COM", backend="vm")


def test_overrides_replace_the_scenario_settings():
    r = TINY.run("COM", backend="vm", dt=2e-4, horizon=0.004, sample_every=5, omega_dot="none")
    assert r.dt == 2e-4 and r.meta["sample_every"] == 5 and r.meta["law"]["omega_dot"] == "none"
    assert len(r.time) == 0.004 / 2e-4 / 5 + 1
    plan = TINY.plan("COM", with_faults=False, backend="vm")
    assert plan.kwargs()["horizon"] == TINY.sim.horizon and plan.formation.faults is None


def test_a_run_leaving_the_envelope_raises_through_the_bridge_with_what_it_computed():
    with pytest.raises(IntegrationError, match="left the envelope") as e:
        TINY.with_sim(envelope={"omega": 1e-3}).run("COM", backend="vm")
    assert e.value.result is not None and e.value.result.meta["truncated"]


def test_problems_are_carried_not_parsed():
    p = ProblemList("thing")
    p.add("a", "a number", "x")
    p.add("b", "a string", 1)
    with pytest.raises(ParameterError) as e:
        p.raise_if_any(ParameterError)
    assert e.value.problems == ["a: expected a number, received 'x'", "b: expected a string, received 1"]
    single = ParameterError("one message")
    assert single.problems == ["one message"]
    # nested: the scenario gathers the gains' own problems, each named by its place in the file
    with pytest.raises(ScenarioError) as e:
        scenario.loads("[gains]\nk_theta = -1.0\nk_omega = -2.0\n")
    named = [m for m in e.value.problems if m.startswith("gains.")]
    assert len(named) == 2 and all("expected" in m for m in named)


@pytest.mark.parametrize("option, value", [("omega_dot", "exactly"), ("ido_observer_input", "both"),
                                           ("observer_init", "random")])
def test_law_options_come_from_the_registry(option, value):
    registry = {"omega_dot": options.OMEGA_DOT, "ido_observer_input": options.IDO_INPUTS,
                "observer_init": options.OBSERVER_INITS}[option]
    with pytest.raises(ParameterError) as e:
        LawConfig(**{option: value})
    assert e.value.problems == [f"{option}: expected {registry.expected()}, received {value!r}"]
    for good in registry:
        LawConfig(**{option: good})                  # every listed value is accepted


def test_the_cli_offers_the_registry_choices(capsys):
    from symform.cli import main

    with pytest.raises(SystemExit):
        main(["simulate", "--omega-dot", "bogus"])
    err = capsys.readouterr().err
    assert all(repr(m) in err for m in options.OMEGA_DOT)


def test_omega_dot_members_are_the_registry():
    assert [m.value for m in options.OmegaDot] == options.OMEGA_DOT.choices
    assert [m.couples for m in options.OmegaDot] == [True, True, False]


def test_locate_inverts_index_and_segments_tile_the_vector():
    block = Block([("theta", 3), ("k", 1), ("omega", 3)])
    lay = FormationLayout(block, 3)
    for drone in (1, 2, 3):
        for name, comps in (("theta", AXES), ("k", ("",)), ("omega", AXES)):
            for c in comps:
                assert lay.locate(lay.index(drone, name, c or 0)) == (drone, name, c)
    with pytest.raises(IndexError):
        lay.locate(lay.size)
    seg = Segments([("x", 4), ("empty", 0), ("k", 1)])
    assert seg.size == 5 and seg.length("empty") == 0 and seg.span("empty", "k") == slice(4, 5)
    parts = seg.split(np.arange(5.0))
    assert np.array_equal(np.concatenate(list(parts.values())), np.arange(5.0))
