"""Tests of symform.scenario: the paper's scenario, TOML round trips, validation messages.

The paper's numbers below are typed from the paper's text (tests/data/paper.txt,
"Each follower ... has identical parameters", "Input saturation limits are ...", "Control
parameters are tuned as follows ..."), not read from the code.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from symform import graph
from symform import scenario as scn
from symform.errors import ScenarioError
from symform.graph import Topology

# --------------------------------------------------------------------- the paper, typed from its text
PAPER_J = (6.23e-3, 6.23e-3, 1.12e-3)          # N m s^2 / rad
PAPER_U_UPPER = (0.04, 0.04, 0.008)            # N m
PAPER_U_LOWER = (-0.04, -0.04, -0.008)
PAPER_MASS, PAPER_ARM = 1.3, 0.26              # kg, m
PAPER_K_THETA = PAPER_K_OMEGA = (500.0, 500.0, 500.0)
PAPER_P_THETA, PAPER_P_OMEGA = (3.0, 3.0, 3.0), (1.0, 1.0, 1.0)
PAPER_H1, PAPER_H2 = (0.01,) * 3, (0.001,) * 3
PAPER_RHO = (0.001, 0.01, 0.1)                 # rho_0, rho_1, rho_2
PAPER_DT, PAPER_HORIZON = 1e-4, 20.0


def test_paper_numbers():
    sc = scn.paper()
    assert sc.n == 4                                             # "one virtual leader and four follower quadrotors"
    # exact comparisons: the same decimal literals parse to the same doubles
    for d in sc.drones:
        assert tuple(d.inertia) == PAPER_J
        assert tuple(d.u_upper) == PAPER_U_UPPER
        assert tuple(d.u_lower) == PAPER_U_LOWER
        assert (d.mass, d.arm) == (PAPER_MASS, PAPER_ARM)
    for g in sc.gains:
        assert tuple(g.k_theta) == PAPER_K_THETA and tuple(g.k_omega) == PAPER_K_OMEGA
        assert tuple(g.p_theta) == PAPER_P_THETA and tuple(g.p_omega) == PAPER_P_OMEGA
        assert tuple(g.h1) == PAPER_H1 and tuple(g.h2) == PAPER_H2
    assert sc.differentiator.order == 2
    assert np.array_equal(sc.differentiator.rho_array, np.repeat(np.array(PAPER_RHO)[:, None], 3, axis=1))
    assert sc.sim.dt == PAPER_DT and sc.sim.horizon == PAPER_HORIZON
    assert sc.sim.steps == 200_000                               # 20 s / 1e-4 s
    # "Initial conditions for all followers are set to zero attitude and angular velocity"
    assert sc.theta0.shape == (4, 3) and not sc.theta0.any()
    assert sc.omega0.shape == (4, 3) and not sc.omega0.any()
    # SIDO: observer + anti-saturation; IDO: observer only; COM: neither
    assert [(c.name, c.observer, c.antisat) for c in sc.protocols] == [
        ("SIDO", True, True), ("IDO", True, False), ("COM", False, False)]
    assert set(sc.topology.edges) == {(0, 1, 1.0), (1, 2, 1.0), (1, 3, 1.0), (2, 3, 1.0), (2, 4, 1.0), (3, 4, 1.0)}


@pytest.mark.parametrize("t", [0.0, 0.7, 3.1, 19.9])
def test_paper_leader_and_disturbance(t):
    sc = scn.paper()
    th0, dth0, _ = (np.asarray(v).ravel() for v in sc.leader.function()(t))
    # Theta_0(t) = 0.2 sin(0.5 t) on every axis; its derivative 0.1 cos(0.5 t). CasADi and
    # numpy evaluate the same libm sin/cos on the same double: 1e-15 absolute on O(0.2) values.
    np.testing.assert_allclose(th0, [0.2 * math.sin(0.5 * t)] * 3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dth0, [0.1 * math.cos(0.5 * t)] * 3, rtol=0, atol=1e-15)
    theta, omega = np.array([0.1, -0.2, 0.3]), np.array([0.4, 0.5, -0.6])
    d = np.asarray(sc.disturbance.function()(theta, omega, t)).ravel()
    # D_ik = 0.3 sin(Theta_ik t) + 1.5 sin(0.5 t); same tolerance argument, values O(2)
    np.testing.assert_allclose(d, 0.3 * np.sin(theta * t) + 1.5 * math.sin(0.5 * t), rtol=0, atol=1e-14)


def test_load_paper_is_the_builtin():
    assert scn.load("paper") == scn.paper()
    assert "paper" in scn.BUILTIN


# --------------------------------------------------------------------- round trips
ROUND_TRIP_TEXTS = {
    "paper": None,
    "overrides": """
name = "overrides"
[drones.3]
inertia = [1e-2, 1.5e-2, 2e-3]
k_theta = [100.0, 200.0, 300.0]
[drones.4]
u_upper = [0.05, 0.05, 0.01]
h1 = 0.02
""",
    "custom-protocols": """
protocols = ["SIDO", "NOAS", "no aux"]
[custom_protocols.NOAS]
observer = true
antisat = false
[custom_protocols."no aux"]
observer = false
antisat = true
""",
    "weighted-edges": """
[graph]
name = "weighted"
edges = [[0, 1, 2.5], [1, 2, 0.5], [1, 3], [2, 3, 4.0], [0, 3, 0.25]]
""",
    "adjacency": """
[graph]
adjacency = [[0, 0, 0], [1.5, 0, 0], [0, 2, 0]]
pinning = [1, 0, 0.5]
[initial]
theta = [[0.1, 0.0, -0.1], [0.0, 0.0, 0.0], [0.2, 0.3, 0.4]]
omega = [0.01, 0.02, 0.03]
""",
    "strings-and-sim": """
name = "tricky \\"quoted\\" name"
description = "line one\\nline two, tab\\t, unicode Θ₀ → ok"
notes = ["a \\\\ backslash", ""]
[leader]
roll = "0.1*sin(t)"
[disturbance]
yaw = "0.5*cos(2*t) + 0.1*dpsi"
[law]
omega_dot = "estimated"
observer_init = "zero"
[differentiator]
order = 3
rho = [0.001, 0.01, 0.1, 1.0]
[simulation]
dt = 0.001
horizon = 0.5
sample_every = 5
method = "euler"
window_start = 0.25
dtilde_threshold = 0.05
""",
}


def _scenario(key):
    text = ROUND_TRIP_TEXTS[key]
    return scn.paper() if text is None else scn.loads(text)


@pytest.mark.parametrize("key", list(ROUND_TRIP_TEXTS))
def test_dumps_is_a_fixed_point(key):
    sc = _scenario(key)
    text = scn.dumps(sc)
    back = scn.loads(text)
    assert scn.dumps(back) == text
    assert back == sc
    for f in ("name", "description", "notes", "topology", "drones", "gains", "leader", "disturbance",
              "differentiator", "law", "protocols", "sim"):
        assert getattr(back, f) == getattr(sc, f), f
    assert back.topology.name == sc.topology.name
    np.testing.assert_array_equal(back.theta0, sc.theta0)        # exact: repr() round-trips doubles
    np.testing.assert_array_equal(back.omega0, sc.omega0)
    assert sc.to_toml() == text


def test_scenario_equality_sees_initial_conditions():
    sc = scn.paper()
    other = sc.with_(theta0=np.full((4, 3), 0.1))
    assert other != sc
    assert sc == scn.paper()
    assert sc != "paper"


def test_per_drone_overrides():
    sc = _scenario("overrides")
    assert tuple(sc.drones[2].inertia) == (1e-2, 1.5e-2, 2e-3)
    assert tuple(sc.gains[2].k_theta) == (100.0, 200.0, 300.0)
    assert tuple(sc.drones[3].u_upper) == (0.05, 0.05, 0.01)
    assert tuple(sc.drones[3].u_lower) == PAPER_U_LOWER          # not overridden: the paper's
    assert tuple(sc.gains[3].h1) == (0.02,) * 3
    for i in (0, 1):
        assert tuple(sc.drones[i].inertia) == PAPER_J and tuple(sc.gains[i].k_theta) == PAPER_K_THETA
    assert "[drones.3]" in scn.dumps(sc) and "[drones.4]" in scn.dumps(sc)


def test_shared_tables_apply_to_every_drone_and_overrides_win():
    sc = scn.loads("[drone]\ninertia = 0.01\n[gains]\nk_omega = 250\n[drones.2]\nk_omega = 100\n")
    assert all(tuple(d.inertia) == (0.01,) * 3 for d in sc.drones)
    assert [g.k_omega[0] for g in sc.gains] == [250.0, 100.0, 250.0, 250.0]


def test_custom_protocols():
    sc = _scenario("custom-protocols")
    assert [(c.name, c.observer, c.antisat) for c in sc.protocols] == [
        ("SIDO", True, True), ("NOAS", True, False), ("no aux", False, True)]
    assert '[custom_protocols."no aux"]' in scn.dumps(sc)
    # without a protocols list, the built-in ones and the custom ones are all run
    sc2 = scn.loads("[custom_protocols.X]\nobserver = false\nantisat = false\n")
    assert [c.name for c in sc2.protocols] == ["SIDO", "IDO", "COM", "X"]


def test_custom_protocols_get_the_shared_law_options():
    sc = scn.loads('[law]\nomega_dot = "none"\n[custom_protocols.X]\nobserver = true\nantisat = false\n')
    assert {c.omega_dot for c in sc.protocols} == {"none"}


def test_weighted_edges():
    topo = _scenario("weighted-edges").topology
    # (source, target, w): target receives from source, a_{target,source} = w; leader -> b
    assert topo.pinning.tolist() == [2.5, 0.0, 0.25]
    assert topo.adjacency[1, 0] == 0.5 and topo.adjacency[2, 0] == 1.0 and topo.adjacency[2, 1] == 4.0
    assert topo.adjacency.sum() == 5.5
    assert topo.name == "weighted"


def test_adjacency_form_equals_edge_form():
    sc = _scenario("adjacency")
    assert sc.n == 3
    same = graph.from_edges([(0, 1), (0, 3, 0.5), (1, 2, 1.5), (2, 3, 2.0)])
    assert sc.topology == same
    assert len(sc.drones) == len(sc.gains) == 3
    np.testing.assert_array_equal(sc.theta0[2], [0.2, 0.3, 0.4])
    np.testing.assert_array_equal(sc.omega0, np.tile([0.01, 0.02, 0.03], (3, 1)))


def test_values_not_given_take_the_papers():
    sc = scn.loads('name = "tiny"\n[simulation]\nhorizon = 0.02\ndt = 0.001\n')
    ref = scn.paper()
    assert sc.name == "tiny" and sc.sim.horizon == 0.02 and sc.sim.dt == 0.001
    for f in ("topology", "drones", "gains", "leader", "disturbance", "differentiator", "protocols"):
        assert getattr(sc, f) == getattr(ref, f), f


def test_load_file_and_name_from_stem(tmp_path):
    path = tmp_path / "my_study.toml"
    path.write_text("[simulation]\nhorizon = 0.02\ndt = 0.001\n", encoding="utf-8")
    sc = scn.load(path)
    assert sc.name == "my_study"
    assert scn.load(str(path)) == sc


def test_load_missing_path(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as ei:
        scn.load(missing)
    msg = str(ei.value)
    assert str(missing) in msg and "does not exist" in msg and "paper" in msg


def test_load_undecodable_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "Gödel"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError) as ei:
        scn.load(path)
    msg = str(ei.value)
    assert str(path) in msg and "expected UTF-8" in msg and "byte 9" in msg   # bytes 0-8 are `name = "G`, then the latin-1 ö


def test_errors_in_a_file_name_the_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("colour = 1\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=re.escape(str(path))):
        scn.load(path)


# --------------------------------------------------------------------- validation
INVALID = [
    # (id, TOML text, every fragment the message must contain)
    ("unknown-top", "colour = 1", ["colour", "unknown key 'colour'", "simulation"]),
    ("unknown-gain", "[gains]\nk_thetaa = 3", ["gains.k_thetaa", "unknown key 'k_thetaa'", "k_theta"]),
    ("unknown-drone", "[drone]\nJ = 1", ["drone.J", "unknown key 'J'", "inertia"]),
    ("unknown-override", "[drones.2]\nk_thetaa = 1", ["drones.2.k_thetaa", "unknown key 'k_thetaa'"]),
    ("unknown-sim", "[simulation]\nsteps = 10", ["simulation.steps", "unknown key 'steps'", "horizon"]),
    ("unknown-graph", "[graph]\nedge = [[0, 1]]", ["graph.edge", "unknown key 'edge'", "edges"]),
    ("unknown-custom", "[custom_protocols.X]\nobserver = true\nantisat = true\naux = 1",
     ["custom_protocols.X.aux", "unknown key 'aux'"]),
    ("string-gain", "[gains]\nk_theta = \"500\"", ["gains.k_theta", "a number or 3 numbers", "'500'"]),
    ("string-dt", "[simulation]\ndt = \"1e-4\"", ["simulation.dt", "a number", "'1e-4'"]),
    ("string-inertia", "[drone]\ninertia = [\"a\", 1, 1]", ["drone.inertia", "a number or 3 numbers", "'a'"]),
    ("bool-sample-every", "[simulation]\nsample_every = true", ["simulation.sample_every", "an integer", "True"]),
    ("float-sample-every", "[simulation]\nsample_every = 10.0", ["simulation.sample_every", "an integer", "10.0"]),
    ("bool-mass", "[drone]\nmass = true", ["drone.mass", "a number", "True"]),
    ("bool-gain", "[gains]\nh1 = false", ["gains.h1", "a number", "False"]),
    ("bool-method", "[simulation]\nmethod = 4", ["simulation.method", "a string", "4"]),
    ("no-spanning-tree", "[graph]\nedges = [[0, 1], [2, 3]]\nn = 3",
     ["graph", "Assumption 4", "follower(s) 2, 3", "follower(s) 2 receive from nobody"]),
    ("graph-both-forms", "[graph]\nedges = [[0, 1]]\nadjacency = [[0]]\npinning = [1]",
     ["graph", "either edges or adjacency + pinning"]),
    ("graph-half-matrix", "[graph]\nadjacency = [[0]]", ["graph", "both adjacency and pinning", "['adjacency']"]),
    ("graph-bad-edge", "[graph]\nedges = [[0, 1], [1]]", ["graph", "edge 1", "(source, target)", "[1]"]),
    ("graph-negative-weight", "[graph]\nedges = [[0, 1], [1, 2, -1.0]]", ["graph", "edge 1 weight", "-1.0"]),
    ("graph-n-mismatch", "[graph]\nadjacency = [[0, 0], [1, 0]]\npinning = [1, 0]\nn = 3",
     ["graph.n", "(2)", "received 3"]),
    ("graph-n-type", "[graph]\nedges = [[0, 1]]\nn = \"1\"", ["graph.n", "positive integer", "'1'"]),
    ("graph-name-type", "[graph]\nedges = [[0, 1]]\nname = 7", ["graph.name", "a string", "7"]),
    ("graph-not-table", "graph = 3", ["graph", "a table", "int"]),
    ("bounds-equal", "[drone]\nu_lower = [-0.04, -0.04, 0.008]\nu_upper = [0.04, 0.04, 0.008]",
     ["drone.u_lower/u_upper (yaw)", "lower < upper", "lower=0.008, upper=0.008"]),
    ("bounds-reversed", "[drone]\nu_lower = [0.05, -0.04, -0.008]\nu_upper = [0.04, 0.04, 0.008]",
     ["drone.u_lower/u_upper (roll)", "lower < upper", "lower=0.05, upper=0.04"]),
    ("bounds-override", "[drones.3]\nu_upper = [-0.05, 0.04, 0.008]",
     ["drones.3.u_lower/u_upper (roll)", "lower < upper", "lower=-0.04, upper=-0.05"]),
    ("inertia-zero", "[drone]\ninertia = [0.0, 6.23e-3, 1.12e-3]", ["drone.inertia", "positive", "0.0"]),
    ("inertia-negative-override", "[drones.2]\ninertia = -1e-3", ["drones.2.inertia", "positive", "-0.001"]),
    ("nan-gain", "[gains]\nk_theta = nan", ["gains.k_theta", "positive finite", "nan"]),
    ("nan-gain-override", "[drones.4]\np_omega = [1, nan, 1]", ["drones.4.p_omega", "positive finite", "nan"]),
    ("zero-gain", "[gains]\nh2 = 0", ["gains.h2", "positive", "0.0"]),
    ("nan-initial", "[initial]\ntheta = [0.0, nan, 0.0]",
     ["initial.theta", "finite numbers", "drone 1 pitch", "drone 4 pitch"]),
    ("inf-initial-row", "[graph]\nedges = [[0, 1], [1, 2]]\n[initial]\nomega = [[0, 0, 0], [0, 0, inf]]",
     ["initial.omega", "finite numbers", "drone 2 yaw"]),
    ("initial-shape", "[initial]\ntheta = [0.0, 0.0]", ["initial.theta", "4 rows of 3 numbers", "shape (2,)"]),
    ("initial-rows", "[initial]\nomega = [[0, 0, 0], [0, 0, 0]]", ["initial.omega", "4 rows of 3 numbers", "shape (2, 3)"]),
    ("initial-string", "[initial]\ntheta = \"zero\"", ["initial.theta", "a number", "'zero'"]),
    ("dt-zero", "[simulation]\ndt = 0.0", ["simulation.dt", "positive finite", "0.0"]),
    ("dt-negative", "[simulation]\ndt = -1e-4", ["simulation.dt", "positive finite", "-0.0001"]),
    ("dt-inf", "[simulation]\ndt = inf", ["simulation.dt", "positive finite", "inf"]),
    ("dt-above-horizon", "[simulation]\ndt = 0.5\nhorizon = 0.1", ["simulation.dt", "no larger than the horizon", "0.5"]),
    ("horizon-not-multiple", "[simulation]\ndt = 0.003\nhorizon = 0.01\nsample_every = 1",
     ["simulation.horizon", "whole number of steps of dt = 0.003", "0.01"]),
    ("sample-every-not-divisor", "[simulation]\ndt = 0.001\nhorizon = 0.01\nsample_every = 3",
     ["simulation.sample_every", "a divisor of the number of steps (10)", "3"]),
    ("sample-every-zero", "[simulation]\nsample_every = 0", ["simulation.sample_every", "positive integer", "0"]),
    ("method", "[simulation]\nmethod = \"rk45\"", ["simulation.method", "'rk4'", "'rk45'"]),
    ("window", "[simulation]\nwindow_start = 25.0", ["simulation.window_start", "[0, horizon = 20.0)", "25.0"]),
    ("unknown-protocol", "protocols = [\"SIDO\", \"PID\"]", ["protocols", "SIDO, IDO, COM", "unknown protocol 'PID'"]),
    ("no-protocols", "protocols = []", ["protocols", "at least one protocol"]),
    ("duplicate-protocols", "protocols = [\"IDO\", \"IDO\"]", ["protocols", "distinct names", "['IDO', 'IDO']"]),
    ("protocols-type", "protocols = \"SIDO\"", ["protocols", "a list of protocol names", "'SIDO'"]),
    ("custom-flag-type", "[custom_protocols.X]\nobserver = 1\nantisat = true",
     ["custom_protocols.X.observer", "true or false", "received 1"]),
    ("law-option", "[law]\nomega_dot = \"guess\"", ["law.omega_dot", "'exact'", "'guess'"]),
    ("differentiator-rho", "[differentiator]\nrho = [0.001, 0.01]",
     ["differentiator.rho", "3 numbers for order 2", "shape (2,)"]),
    ("drone-number", "[drones.5]\nmass = 1.0", ["drones.5", "between 1 and 4", "'5'"]),
    ("drone-override-not-table", "drones = { 2 = 3 }", ["drones.2", "a table", "3"]),
    ("leader-unknown-name", "[leader]\npitch = \"sin(x)\"", ["leader.pitch", "unknown name 'x'", "symbol t"]),
    ("disturbance-not-string", "[disturbance]\nroll = 1.5", ["disturbance.roll", "an expression string", "1.5"]),
    ("name-type", "name = 5", ["name", "a string", "5"]),
    ("notes-type", "notes = \"one\"", ["notes", "a list of strings", "'one'"]),
    ("toml-syntax", "[gains\nk_theta = 1", ["expected valid TOML", "syntax error", "line 1"]),
    ("toml-duplicate-key", "[gains]\nh1 = 1\nh1 = 2", ["expected valid TOML", "syntax error"]),
]


@pytest.mark.parametrize("text, fragments", [c[1:] for c in INVALID], ids=[c[0] for c in INVALID])
def test_invalid_scenarios_name_the_field(text, fragments):
    with pytest.raises(ScenarioError) as ei:
        scn.loads(text)
    msg = str(ei.value)
    for frag in fragments:
        assert frag in msg, (frag, msg)


@pytest.mark.parametrize("table, where", [
    ("", ""), ("[graph]\n", "graph."), ("[drone]\n", "drone."), ("[drones.2]\n", "drones.2."),
    ("[gains]\n", "gains."), ("[leader]\n", "leader."), ("[disturbance]\n", "disturbance."),
    ("[differentiator]\n", "differentiator."), ("[law]\n", "law."), ("[initial]\n", "initial."),
    ("[simulation]\n", "simulation."), ("[custom_protocols.X]\n", "custom_protocols.X."),
], ids=lambda v: v.strip("[]\n.") or "top")
def test_every_table_rejects_unknown_keys(table, where):
    with pytest.raises(ScenarioError) as ei:
        scn.loads(f"{table}zzz_typo = 1\n")
    msg = str(ei.value)
    assert f"{where}zzz_typo: expected one of the keys" in msg and "unknown key 'zzz_typo'" in msg


def test_shared_table_problem_reported_once():
    # one bad value in [gains] is one problem, not one per drone
    with pytest.raises(ScenarioError) as ei:
        scn.loads("[gains]\nk_theta = -1")
    msg = str(ei.value)
    assert "(1 problem)" in msg and msg.count("gains.k_theta") == 1


def test_several_problems_in_one_error():
    text = """
colour = "blue"
[gains]
k_thetaa = 1
h1 = nan
[drone]
inertia = 0
[drones.3]
u_upper = [-1, 0.04, 0.008]
[simulation]
dt = -1.0
[initial]
theta = [nan, 0, 0]
protocols = ["PID"]
"""  # the last line sits inside [initial]: TOML makes it the unknown key initial.protocols
    with pytest.raises(ScenarioError) as ei:
        scn.loads(text)
    msg = str(ei.value)
    expected = ["colour", "gains.k_thetaa", "gains.h1", "drone.inertia", "drones.3.u_lower/u_upper (roll)",
                "simulation.dt", "initial.theta", "initial.protocols"]
    for frag in expected:
        assert frag in msg, (frag, msg)
    # one bullet per problem, and the header counts them
    bullets = re.findall(r"^  - ", msg, flags=re.M)
    assert f"({len(bullets)} problems)" in msg
    assert len(bullets) == len(expected)


HOSTILE = [
    "__import__('os').system('touch {path}')",
    "eval(\"__import__('os').system('touch {path}')\")",
    "(lambda: __import__('os').system('touch {path}'))()",
    "open('{path}', 'w')",
    "t.__class__.__bases__[0].__subclasses__()",
    "[x for x in (1,)]",
]


@pytest.mark.parametrize("template", HOSTILE, ids=range(len(HOSTILE)))
def test_hostile_disturbance_is_rejected_without_running(tmp_path, template):
    target = tmp_path / "symform_pwned"
    expression = template.format(path=target)
    text = f"[disturbance]\nroll = {json.dumps(expression)}\n"   # a JSON string is a valid TOML basic string
    with pytest.raises(ScenarioError) as ei:
        scn.loads(text)
    assert "disturbance.roll" in str(ei.value)
    assert not target.exists()


def test_hostile_expression_from_the_brief():
    target = Path("/tmp/symform_pwned")
    existed = target.exists()
    text = "[disturbance]\nroll = \"__import__('os').system('touch /tmp/symform_pwned')\"\n"
    with pytest.raises(ScenarioError) as ei:
        scn.loads(text)
    assert "disturbance.roll" in str(ei.value) and "__import__" in str(ei.value)
    assert existed or not target.exists()


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


def test_python_api_validates_too():
    sc = scn.paper()
    with pytest.raises(ScenarioError, match=r"initial\.theta: expected an array of shape \(4, 3\)"):
        sc.with_(theta0=np.zeros((3, 3)))
    with pytest.raises(ScenarioError, match="drones: expected 4 entries"):
        sc.with_(drones=sc.drones[:2])
    with pytest.raises(ScenarioError, match="dt: expected a positive finite number"):
        sc.with_sim(dt=0.0)
    with pytest.raises(ScenarioError, match="unknown protocol 'PID'; this scenario has SIDO, IDO, COM"):
        sc.protocol("PID")
    assert sc.with_(topology=Topology(np.zeros((4, 4)), np.ones(4))).topology == graph.star(4)
