"""The report as a reader sees it: escaped table cells, the paper's LaTeX as text, figures, a real browser."""
from __future__ import annotations

import ast
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import PAPER_TXT, ROOT, TINY
from symform import paperdata, scenario, study
from symform.report import html, latex, md
from symform.verify import audit, paper

#: Every sentence of the paper a report quotes.
QUOTES = {**{f"paperdata.{k}": v for k, v in paperdata.QUOTES.items()},
          **{f"verify.paper.{k}": v for k, v in paper.REFERENCES.items()},
          **{f"verify.audit.{k}": getattr(audit, k) for k in ("REF_BOUND", "REF_LEMMA1", "REF_CONDITIONS",
                                                              "REF_FINITE")}}


# ====================================================================== LaTeX -> text
@pytest.mark.parametrize("name", sorted(QUOTES))
def test_every_quote_the_report_uses_converts_to_plain_text(name):
    rendered = html.render(f"> {md.quote(QUOTES[name])}\n")
    body = rendered.split("<body>", 1)[1]
    assert "<em>" not in body and "<strong>" not in body, body     # no stray emphasis from _ or *
    shown = re.sub(r"<[^>]+>", "", body)
    assert not re.search(r"[\\$]|\^|_\{|\{\w", shown), shown


@pytest.mark.parametrize("tex, text", [
    (r"$\tilde{D}_i$", "D̃ᵢ"),
    (r"$\dot{\mu}_{0i} = \hat{D}_i – D_i$", "μ̇₀ᵢ = D̂ᵢ – Dᵢ"),
    (r"$h_{1ik} \geq 1.5\sqrt{P_i}$", "h₁ᵢₖ ≥ 1.5√Pᵢ"),
    (r"$\frac{1}{2} \|G_i\|^2$", "1/2 ‖Gᵢ‖²"),
    (r"$\frac{\sqrt{2\gamma / \alpha}}{\sigma}$", "√(2γ / α)/σ"),
    (r"$\Theta_i \in \mathbb{R}^3$", "Θᵢ ∈ ℝ³"),
    (r"$(\mathcal{L} + \mathcal{B}) \otimes I_3$", "(ℒ + ℬ) ⊗ I₃"),
    (r"$\sum_{i=1}^N \lambda_{\min}(K_{\Omega i})$", "Σᵢ₌₁ᴺ λₘᵢₙ(K_Ωi)"),
    (r"$\text{sat}(U_i) + \operatorname{sgn}(\xi)$", "sat(Uᵢ) + sgn(ξ)"),
    (r"$\int_0^t \overline{U} \, d\tau$", "∫₀ᵗ U̅ dτ"),
    (r"$\underline{\sigma}$", "σ̲"),
    (r"$A^{-1} B^T$", "A⁻¹ Bᵀ"),
    (r"$x^{N \times N}$", "x^(N×N)"),
    (r"$\left\{ a \right.$", "{ a"),
    (r"$$\begin{bmatrix} a & b \\ c & d \end{bmatrix}$$", "[a , b ; c , d]"),
])
def test_latex_subset(tex, text):
    assert latex.to_text(tex) == text


def test_an_unknown_latex_command_is_named():
    with pytest.raises(ValueError, match=r"expected a command this converter knows, received \\frobnicate"):
        latex.to_text(r"$\frobnicate{x}$")


@pytest.mark.skipif(not PAPER_TXT.exists(), reason=f"the paper is not at {PAPER_TXT}")
def test_the_whole_paper_converts():
    """Every formula of the paper, not only today's quotes: a new quote will convert too."""
    text = latex.to_text(PAPER_TXT.read_text(encoding="utf-8"))
    assert "\\" not in text and "$" not in text


# ====================================================================== tables
def test_a_pipe_in_a_cell_is_escaped_and_the_table_renders():
    lines = md.table(["protocol", "max |D̃| (rad/s²)", "code"], [["SIDO", "|x| = 1", "`a|b`"]])
    assert lines[0] == r"| protocol | max \|D̃\| (rad/s²) | code |" and lines[1] == "|---|---|---|"
    page = html.render("\n".join(lines) + "\n")
    assert "<table>" in page and "|---" not in page
    assert "<th>max |D̃| (rad/s²)</th>" in page and "<td>|x| = 1</td>" in page
    assert "<td><code>a|b</code></td>" in page                  # the escape's backslash is not shown in code


def test_a_row_of_the_wrong_width_is_refused():
    with pytest.raises(ValueError, match="table row 0: expected 2 cells as in the header, received 3"):
        md.table(["a", "b"], [[1, 2, 3]])


def test_tables_scroll_inside_their_own_box():
    page = html.render(md.table(["a"], [["1"]])[0] + "\n|---|\n| 1 |\n")
    assert '<div class="table"><table>' in page and "overflow-x: auto" in page


# ====================================================================== structure
def test_the_fault_report_does_not_import_the_paper_report():
    """No import cycle report.faults <-> report.paper: the helpers they share live in fileio, md, numbers."""
    code = "import sys, symform.report.faults; print('symform.report.paper' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


def test_no_function_of_the_report_or_the_cli_is_over_100_lines():
    files = sorted((ROOT / "symform" / "report").glob("*.py")) + [ROOT / "symform" / "cli.py"]
    long = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 100:
                long.append(f"{path.name}:{node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert long == []


# ====================================================================== figures
def test_the_attitude_legend_is_outside_every_axes(monkeypatch):
    from symform.report import figures

    sc = scenario.loads(TINY)
    runs = study.run_protocols(sc, backend="vm")
    captured = {}

    def keep(fig, path):
        fig.canvas.draw()
        captured["fig"] = fig
        return Path(path)

    monkeypatch.setattr(figures, "save", keep)
    figures.attitude(runs, Path("attitude.png"))
    fig = captured["fig"]
    renderer = fig.canvas.get_renderer()
    boxes = [lg.get_window_extent(renderer) for lg in fig.legends] + [
        ax.get_legend().get_window_extent(renderer) for ax in fig.axes if ax.get_legend() is not None]
    assert len(boxes) == 1
    for ax in fig.axes:
        assert not boxes[0].overlaps(ax.get_window_extent(renderer)), ax.get_title()


# ====================================================================== a real browser
def _check_html():
    spec = importlib.util.spec_from_file_location("check_html", ROOT / "analysis" / "check_html.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("check_html", mod)               # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_the_report_renders_cleanly_in_headless_chromium(tmp_path):
    """A short paper report, loaded at 1280 px in Chromium: no raw tables or TeX, no sideways scroll, images load."""
    check_html = _check_html()
    if check_html.find_chromium() is None:
        pytest.skip("no Chromium on PATH (Debian: apt-get install chromium): the browser check cannot run")
    from symform.report import paper as report

    files = report.build(scenario.paper().with_sim(horizon=0.05), tmp_path, progress=None, verify_points=1000)
    shot = tmp_path / "shot.png"
    result = check_html.check(files.directory / "report.html", width=1280, screenshot=shot)
    assert result.ok, result.problems
    assert result.images == len(files.figures) and result.tables >= 10
    assert shot.stat().st_size > 100_000                          # a full-page picture, not a blank one
