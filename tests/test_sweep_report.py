"""The sweep report (hydrojax.sweep.report) on a synthetic results frame: files written, the front table, the paper
design's rank and distance (checked against hydrojax.sweep.pareto), counts by status, determinism, and the edge
cases a sweep produces (NaN metrics, CSV round trip, no front, categorical colouring)."""
import base64
import json
import re
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from hydrojax.sweep.pareto import distance_to_front, non_dominated, rank_of
from hydrojax.sweep.report import constraint_ok, write_report

OBJECTIVES = [{"metric": "combined.mpg_label", "sense": "max"}, {"metric": "accel.t_0_60_s", "sense": "min"}]
CONSTRAINTS = [{"metric": "udds.trace_ok", "op": "==", "value": True},
               {"metric": "accel.t_0_60_s", "op": "<=", "value": 14.0}]
VARIED = ["wheel_pm.displacement", "accumulator.volume", "layout"]


def _results(n=48, seed=0):
    rng = np.random.default_rng(seed)
    disp = rng.uniform(40e-6, 80e-6, n)
    vol = rng.uniform(0.05, 0.1, n)
    layout = np.array(["4WD", "FWD-110"])[rng.integers(0, 2, n)]
    t060 = 8.0 + 6.0 * (80e-6 - disp) / 40e-6 + rng.normal(0, 0.3, n)       # bigger motors: quicker ...
    mpg = 14.0 + 0.1 * t060 ** 1.5 + 20.0 * vol + rng.normal(0, 0.3, n)      # ... and thirstier
    status = np.array(["ok"] * n, dtype=object)
    reason = np.array([""] * n, dtype=object)
    status[[3, 11]] = "could not follow"
    reason[[3, 11]] = "udds: 40 s outside the EPA band (worst 6.1 mph)"
    status[17] = "diverged"
    reason[17] = "accel: NaN/Inf in the states or sums"
    mpg[17] = t060[17] = np.nan
    status[29] = "invalid"
    reason[29] = "accumulator.p_precharge >= accumulator.p_max"
    mpg[29] = t060[29] = np.nan
    trace_ok = status != "could not follow"
    trace_ok[5] = False                             # ok status but violating a constraint
    df = pd.DataFrame({"design_id": [f"d{i:04d}" for i in range(n)], "kind": "design",
                       "wheel_pm.displacement": disp, "accumulator.volume": vol, "layout": layout,
                       "udds.mpg_label": mpg * 1.1, "hwfet.mpg_label": mpg * 0.9, "combined.mpg_label": mpg,
                       "accel.t_0_60_s": t060, "udds.trace_ok": trace_ok, "status": status, "reason": reason})
    refs = pd.DataFrame({"design_id": ["paper", "conventional"], "kind": ["paper", "conventional"],
                         "wheel_pm.displacement": [np.nan, np.nan], "accumulator.volume": [np.nan, np.nan],
                         "layout": ["", ""], "udds.mpg_label": [18.0, 15.0], "hwfet.mpg_label": [16.0, 19.0],
                         "combined.mpg_label": [15.6, 16.5], "accel.t_0_60_s": [11.5, 9.0],
                         "udds.trace_ok": [True, True], "status": ["ok", "ok"], "reason": ["", ""]})
    return pd.concat([refs, df], ignore_index=True)


def _config(color_by="wheel_pm.displacement"):
    return dict(name="synthetic", objectives=OBJECTIVES, constraints=CONSTRAINTS, varied=VARIED, color_by=color_by)


def _front(df):
    vals = df[[o["metric"] for o in OBJECTIVES]].to_numpy(float)
    feas = (df["kind"] == "design").to_numpy() & (df["status"] == "ok").to_numpy()
    for c in CONSTRAINTS:
        feas &= constraint_ok(df, c)
    return vals, feas, non_dominated(vals, ["max", "min"], feas)


def test_write_report(tmp_path):
    df = _results()
    vals, feas, front = _front(df)
    assert 2 <= front.sum() < 20
    files = write_report(str(tmp_path), df, _config(), front)
    assert files == ["pareto.png", "effects.png", "report.md", "report.html"]
    for f in files:
        assert (tmp_path / f).stat().st_size > 1000 if f.endswith(".png") else (tmp_path / f).exists()
        if f.endswith(".png"):
            assert (tmp_path / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "report.md").read_text()
    assert md.startswith("# Design sweep `synthetic`")
    assert "![pareto](pareto.png)" in md and "![effects](effects.png)" in md

    # counts by status
    assert "| ok | 44 |" in md and "| could not follow | 2 |" in md and "| diverged | 1 |" in md
    assert "| invalid | 1 |" in md and "| **all** | 48 |" in md
    assert f"{int(feas.sum())} of those have every objective finite" in md

    # the front table: every front design once, in order of decreasing MPG
    table = md.split("## The Pareto front")[1].split("##")[0]
    ids = re.findall(r"^\| \d+ \| `(d\d{4})` \|", table, flags=re.M)
    assert sorted(ids) == sorted(df["design_id"][front])
    mpg = df.set_index("design_id").loc[ids, "combined.mpg_label"].to_numpy()
    assert (np.diff(mpg) <= 0).all()
    assert "| # | design | `wheel_pm.displacement` | `accumulator.volume` | `layout` | `combined.mpg_label` | " \
           "`accel.t_0_60_s` |" in table

    # the paper design's rank and distance, as pareto.py gives them
    paper = vals[0]
    rank = rank_of(paper, vals, ["max", "min"], feas)
    assert rank > 0             # the synthetic paper design sits inside the cloud
    fv = vals[front]
    scale = np.ptp(fv, axis=0)
    dist = distance_to_front(paper, fv, ["max", "min"], scale)
    line = next(x for x in md.splitlines() if x.startswith("- **Paper design**"))
    assert f"dominance rank **{rank}**" in line
    assert f"Normalised distance to the front: **{dist:.3g}**" in line
    assert "- **Conventional truck**" in md

    # where the front lies; constraint violations counted
    assert "| `accel.t_0_60_s` |" in md.split("## Where the front lies")[1]
    assert "| `layout` |" in md.split("## Where the front lies")[1]
    assert "| `udds.trace_ok == true` | 1 |" in md      # design 5: ok but off the trace
    assert not re.search(r"20\d\d-\d\d-\d\d", md)        # no timestamps

    # deterministic
    write_report(str(tmp_path / "again"), df, _config(), front)
    assert (tmp_path / "again" / "report.md").read_text() == md


def test_report_after_csv_round_trip_with_categorical_colour(tmp_path):
    """results.csv read back (bools as objects where NaN sits, empty strings as NaN), colour by a categorical
    input, and the front computed by write_report itself."""
    df = _results(seed=1)
    df["udds.trace_ok"] = df["udds.trace_ok"].astype(object)
    df.loc[df["design_id"] == "d0017", "udds.trace_ok"] = np.nan
    path = tmp_path / "results.csv"
    df.to_csv(path, index=False)
    back = pd.read_csv(path)
    _, _, front = _front(df)
    files = write_report(str(tmp_path / "out"), back, _config(color_by="layout"), None)
    md = (tmp_path / "out" / "report.md").read_text()
    table = md.split("## The Pareto front")[1].split("##")[0]
    assert sorted(re.findall(r"`(d\d{4})`", table)) == sorted(df["design_id"][front])
    assert files[-2:] == ["report.md", "report.html"]


def test_report_without_front_or_references(tmp_path):
    df = _results()
    df = df[df["kind"] == "design"].head(12).copy()
    df["status"] = "could not follow"
    files = write_report(str(tmp_path), df, dict(name="empty", objectives=OBJECTIVES, constraints=[], varied=[],
                                                 color_by=None), np.zeros(len(df), bool))
    assert files == ["pareto.png", "report.md", "report.html"]
    md = (tmp_path / "report.md").read_text()
    assert "no front" in md and "Paper design**: not in the results" in md


def test_mask_length_is_checked(tmp_path):
    with pytest.raises(ValueError, match="pareto_mask"):
        write_report(str(tmp_path), _results(), _config(), np.zeros(3, bool))


def _figure(page: str, fid: str) -> dict:
    """A figure's JSON from report.html (its ``<script type="application/json" id="<fid>-json">`` block)."""
    m = re.search(rf"<script type='application/json' id='{fid}-json'>(.*?)</script>", page, flags=re.S)
    return json.loads(m.group(1))


def _array(v):
    """A plotly JSON array: a list, or plotly 6's typed-array form {dtype, bdata}."""
    if isinstance(v, dict):
        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"]))
    return np.asarray(v)


class _Resources(HTMLParser):
    """Every src/href attribute, every tag name."""

    def __init__(self):
        super().__init__()
        self.urls, self.tags = [], set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        self.urls += [v for k, v in attrs if k in ("src", "href") and v]


def test_report_html_holds_every_feasible_design_and_loads_nothing_from_elsewhere(tmp_path):
    df = _results()
    _, feas, front = _front(df)
    write_report(str(tmp_path), df, _config(), front)
    page = (tmp_path / "report.html").read_text()
    pareto = _figure(page, "pareto")
    ids = {t["name"].split(" (")[0]: [row[0] for row in t["customdata"]] for t in pareto["data"]}
    assert sorted(ids["meets every constraint"]) == sorted(df["design_id"][feas])
    assert sorted(ids["Pareto front"]) == sorted(df["design_id"][front])
    assert ids["paper design"] == ["paper"] and ids["conventional truck"] == ["conventional"]
    trace = next(t for t in pareto["data"] if t["name"].startswith("meets every constraint"))
    rows = df.set_index("design_id").loc[ids["meets every constraint"]]
    np.testing.assert_allclose(_array(trace["x"]), rows["accel.t_0_60_s"])        # each point where it belongs
    np.testing.assert_allclose(_array(trace["y"]), rows["combined.mpg_label"])
    assert "wheel_pm.displacement" in trace["hovertemplate"] and "layout" in trace["hovertemplate"]
    lines = _figure(page, "parallel")["data"][0]
    assert len(_array(lines["dimensions"][0]["values"])) == feas.sum()
    assert _array(lines["line"]["color"]).sum() == front.sum()
    # self-contained: plotly.js inline, no resource from another host (a relative link to show_<id>/ is local)
    res = _Resources()
    res.feed(page)
    assert "Plotly.newPlot" in page and len(page) > 1_000_000                    # the library is in the page
    assert not [u for u in res.urls if re.match(r"^(https?:)?//", u)], res.urls
    assert not res.tags & {"link", "iframe", "img", "object", "embed"}
    assert not re.search(r"<script[^>]+src=", page)
    calls = re.findall(r"Plotly\.newPlot\('(\w+)',f\.data,f\.layout,\{([^}]*)\}\)", page)
    assert [c[0] for c in calls] == ["pareto", "parallel"]
    assert all("showSendToCloud:false" in c[1] for c in calls)            # no button that uploads the data
    assert "python -m hydrojax.sweep show" in page and "d0" in page.split("The front's designs")[1]


def test_report_html_draws_the_second_front_on_the_dp_bounds(tmp_path):
    # scenarios.optimal: the page's second scatter ranks the same designs on their DP bounds (combined.mpg_label ->
    # combined.mpg_label_dp), its front the non-dominated set of those values, not the heuristic's
    df = _results()
    _, feas, front = _front(df)
    rng = np.random.default_rng(1)
    df["combined.mpg_label_dp"] = df["combined.mpg_label"] * rng.uniform(1.05, 1.4, len(df))
    write_report(str(tmp_path), df, _config(), front)
    page = (tmp_path / "report.html").read_text()
    calls = re.findall(r"Plotly\.newPlot\('(\w+)',", page)
    assert calls == ["pareto", "pareto_dp", "parallel"]
    dp = _figure(page, "pareto_dp")
    ids = {t["name"].split(" (")[0]: [row[0] for row in t["customdata"]] for t in dp["data"]}
    vals = df[["combined.mpg_label_dp", "accel.t_0_60_s"]].to_numpy(float)
    dp_front = non_dominated(vals, ["max", "min"], feas)
    assert sorted(ids["Pareto front"]) == sorted(df["design_id"][dp_front])
    assert set(df["design_id"][dp_front]) != set(df["design_id"][front])       # a different front, drawn as such
    trace = next(t for t in dp["data"] if t["name"].startswith("meets every constraint"))
    rows = df.set_index("design_id").loc[ids["meets every constraint"]]
    np.testing.assert_allclose(_array(trace["y"]), rows["combined.mpg_label_dp"])
    assert "(DP bound)" in dp["layout"]["title"]["text"]
