"""``report.html``: the sweep's report as one self-contained interactive page (plotly), beside ``report.md``.

Opens offline: plotly.js is inlined once, each figure's data sits in a ``<script type="application/json">`` block
(``<id>-json``) that one inline script hands to ``Plotly.newPlot``, and nothing references another host. Sections:
the Pareto scatter (every design, its inputs and metrics on hover; status, constraint and front marked; the
references), with ``scenarios.optimal`` the same scatter on the DP bounds (the second front), parallel coordinates
of the feasible designs with the front highlighted, the sensitivity chart when the sweep has one, and the front's
designs with their ``show`` histories (linked where ``show_<id>/`` exists, else the command that draws them).
Written from the same ``_Sweep`` the markdown report reads, so the numbers are the same.
"""
from __future__ import annotations

import html
import os

import numpy as np

from ..fileio import write_atomic

__all__ = ["write_html", "FIGURES"]

# element ids of the figures (``<id>`` and ``<id>-json``)
FIGURES = ("pareto", "pareto_dp", "parallel", "sensitivity")
# plotly.js's modebar: no "send to Chart Studio" button (plotly.js 3 shows it by default; it uploads the data)
_CONFIG = "responsive:true,displaylogo:false,showSendToCloud:false"
WEBGL_ABOVE = 5000             # designs above which the scatter is drawn with WebGL (SVG slows down past ~10k points)
_ESCAPE = {"<": "\\u003c", ">": "\\u003e", "&": "\\u0026"}        # JSON inside <script>: no "</script>" possible


def _json(fig) -> str:
    text = fig.to_json()
    for a, b in _ESCAPE.items():
        text = text.replace(a, b)
    return text


def _hover(sw, rows, columns):
    """customdata (one row per point) and a hovertemplate naming every column."""
    data = [[str(sw.ids[i]), str(sw.status[i])] + [_cell(sw.df[c].iloc[i]) for c in columns] for i in rows]
    lines = ["<b>%{customdata[0]}</b> (%{customdata[1]})"]
    lines += [f"{html.escape(c)} = %{{customdata[{k + 2}]}}" for k, c in enumerate(columns)]
    return data, "<br>".join(lines) + "<extra></extra>"


def _cell(v):
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f"{x:.5g}" if np.isfinite(x) else str(x)


def _pareto(sw, xi, yi, what=""):
    import plotly.graph_objects as go  # heavy: plotly only for report.html
    x, y = sw.values[:, xi], sw.values[:, yi]
    columns = list(dict.fromkeys(sw.metrics + sw.varied + [c["metric"] for c in sw.constraints]))
    drawable = np.isfinite(x) & np.isfinite(y)
    scatter = go.Scatter if sw.is_design.sum() <= WEBGL_ABOVE else go.Scattergl   # SVG draws anywhere, WebGL fast
    fig = go.Figure()

    def add(mask, name, **marker):
        rows = np.flatnonzero(mask & drawable)
        if len(rows):
            data, template = _hover(sw, rows, columns)
            fig.add_trace(scatter(x=x[rows], y=y[rows], mode="markers", name=f"{name} ({len(rows)})",
                                       customdata=data, hovertemplate=template, marker=marker))

    design_ok = sw.is_design & sw.ok & sw.full
    add(sw.is_design & ~sw.ok, "status not ok", color="rgba(150,150,150,0.35)", size=5)
    add(sw.is_design & sw.ok & ~sw.full, "screened out (quasi-static values)", color="rgba(120,120,120,0.3)", size=5)
    add(design_ok & ~sw.meets_all, "ok, violates a constraint", color="rgba(90,90,90,0.5)", size=6, symbol="x")
    feasible = design_ok & sw.meets_all
    if sw.color_by is not None and sw.numeric_varied.get(sw.color_by, False):
        rows = np.flatnonzero(feasible & drawable)
        c = sw.df[sw.color_by].to_numpy(float)
        add(feasible, "meets every constraint", size=7, color=c[rows], colorscale="Viridis", showscale=True,
            colorbar=dict(title=sw.color_by))
    elif sw.color_by is not None:
        cats = sw.df[sw.color_by].astype(str).to_numpy()
        for cat in sorted(set(cats[feasible])):
            add(feasible & (cats == cat), f"{sw.color_by} = {cat}", size=7)
    else:
        add(feasible, "meets every constraint", size=7)
    fr = np.flatnonzero(sw.front & drawable)
    if len(fr):
        fr = fr[np.argsort(x[fr], kind="stable")]
        data, template = _hover(sw, fr, columns)
        fig.add_trace(go.Scatter(x=x[fr], y=y[fr], mode="lines+markers", name=f"Pareto front ({len(fr)})",
                                 customdata=data, hovertemplate=template, line=dict(color="crimson", width=1.5),
                                 marker=dict(size=11, color="rgba(0,0,0,0)", line=dict(color="crimson", width=2))))
    for key, symbol, color in (("paper", "star", "gold"), ("conventional", "square", "black")):
        if key in sw.refs and drawable[sw.refs[key][0]]:
            i, label = sw.refs[key]
            data, template = _hover(sw, [i], columns)
            fig.add_trace(go.Scatter(x=[x[i]], y=[y[i]], mode="markers+text", name=label, text=[label],
                                     textposition="top right", customdata=data, hovertemplate=template,
                                     marker=dict(size=16, symbol=symbol, color=color, line=dict(color="black",
                                                                                                width=1))))
    fig.update_layout(title=f"{sw.name}{what}: {int(sw.is_design.sum())} designs, {int(sw.feasible.sum())} feasible, "
                            f"{int(sw.front.sum())} on the front (hover a point for its inputs and metrics)",
                      xaxis_title=f"{sw.metrics[xi]} ({sw.senses[xi]})",
                      yaxis_title=f"{sw.metrics[yi]} ({sw.senses[yi]})", height=700, template="plotly_white",
                      legend=dict(orientation="h", yanchor="top", y=-0.12, x=0))
    return fig


def _parallel(sw):
    import plotly.graph_objects as go  # heavy: plotly only for report.html
    rows = np.flatnonzero(sw.feasible)
    dims = []
    for v in sw.varied:
        col = sw.df[v].iloc[rows]
        if sw.numeric_varied[v]:
            dims.append(dict(label=v, values=col.to_numpy(float)))
        else:
            cats = sorted(set(col.astype(str)))
            code = {c: k for k, c in enumerate(cats)}
            dims.append(dict(label=v, values=[code[c] for c in col.astype(str)], tickvals=list(range(len(cats))),
                             ticktext=cats))
    for k, m in enumerate(sw.metrics):
        dims.append(dict(label=f"{m} ({sw.senses[k]})", values=sw.values[rows, k]))
    on_front = sw.front[rows].astype(float)
    order = np.argsort(on_front, kind="stable")             # the front drawn last, on top
    for d in dims:
        d["values"] = np.asarray(d["values"])[order]
    fig = go.Figure(go.Parcoords(line=dict(color=on_front[order], colorscale=[[0, "rgba(100,130,200,0.25)"],
                                                                             [1, "crimson"]], cmin=0, cmax=1),
                                 dimensions=dims, labelangle=-20, labelside="top"))
    fig.update_layout(title=f"The {len(rows)} feasible designs, the {int(sw.front.sum())} on the front in red (drag "
                            "along an axis to filter)", height=600, template="plotly_white",
                      margin=dict(l=80, r=80, t=170, b=40))
    return fig


def _sensitivity(indices, kind):
    import plotly.graph_objects as go  # heavy: plotly only for report.html
    from plotly.subplots import make_subplots  # heavy: plotly only for report.html
    metrics = list(dict.fromkeys(indices["metric"]))
    a, b = ("ST", "S1") if kind == "sobol" else ("mu_star", "sigma")
    fig = make_subplots(rows=1, cols=len(metrics), subplot_titles=metrics, horizontal_spacing=0.12)
    for j, m in enumerate(metrics):
        t = indices[indices["metric"] == m].sort_values("rank", ascending=False)
        for col, color in ((b, "#ff7f0e"), (a, "#1f77b4")):
            err = t[f"{col}_conf"].astype(float) if f"{col}_conf" in t else None
            fig.add_trace(go.Bar(y=t["input"], x=t[col].astype(float), orientation="h", name=col,
                                 marker_color=color, showlegend=j == 0, legendgroup=col,
                                 error_x=None if err is None else dict(type="data", array=err)), 1, j + 1)
    fig.update_layout(barmode="group", title=f"Global sensitivity ({'Sobol' if kind == 'sobol' else 'Morris'}, "
                                             "SALib; bootstrap intervals)",
                      height=180 + 26 * indices["input"].nunique(), template="plotly_white")
    return fig


def _front_table(sw, out_dir) -> str:
    rows = sw.front_order()
    if not len(rows):
        return "<p>No design is on the front.</p>"
    head = "".join(f"<th>{html.escape(c)}</th>" for c in ["design", *sw.metrics, *sw.varied, "histories"])
    body = []
    for i in rows:
        did = str(sw.ids[i])
        folder = f"show_{did}"
        if os.path.isdir(os.path.join(out_dir, folder)):
            pngs = sorted(f for f in os.listdir(os.path.join(out_dir, folder)) if f.endswith(".png"))
            hist = " ".join(f'<a href="{folder}/{html.escape(f)}">{html.escape(f[:-4])}</a>' for f in pngs)
        else:
            hist = f"<code>python -m hydrojax.sweep show {html.escape(out_dir)} --design {did}</code>"
        cells = [did] + [_cell(sw.df[c].iloc[i]) for c in sw.metrics + sw.varied]
        body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + f"<td>{hist}</td></tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


_STYLE = """body{font-family:system-ui,sans-serif;margin:24px;max-width:1400px}table{border-collapse:collapse;
font-size:12px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}th{background:#f3f3f3}
code{font-size:11px}"""


def write_html(out_dir, sw, indices=None, kind=None, dp=None) -> str:
    """Write ``report.html`` for the sweep ``sw`` (``report._Sweep``); with ``dp`` (the same sweep ranked on its DP
    bounds, ``scenarios.optimal``) its second front; with ``indices`` (the sensitivity table) and its ``kind``, its
    sensitivity chart. Returns the file name."""
    from plotly.offline import get_plotlyjs  # heavy: plotly only for report.html
    figures = []
    if len(sw.metrics) >= 2:
        xi, yi = (0, 1) if sw.senses[0] == "min" and sw.senses[1] == "max" else (1, 0)
        figures.append(("pareto", "Pareto front", _pareto(sw, xi, yi)))
        if dp is not None:
            figures.append(("pareto_dp", "Pareto front on the DP bound (what each design's hardware could do under "
                                         "the best engine controller)", _pareto(dp, xi, yi, " (DP bound)")))
    if sw.feasible.any() and (sw.varied or len(sw.metrics) > 1):
        figures.append(("parallel", "Feasible designs", _parallel(sw)))
    if indices is not None:
        figures.append(("sensitivity", "Global sensitivity", _sensitivity(indices, kind)))
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(sw.name)}: sweep report</title>",
             f"<style>{_STYLE}</style><script>{get_plotlyjs()}</script></head><body>",
             f"<h1>Design sweep <code>{html.escape(sw.name)}</code></h1>",
             "<p>Generated by <code>python -m hydrojax.sweep</code> from <code>results.csv</code> of the same run; "
             "<code>report.md</code> has the tables and their explanations.</p>"]
    for fid, title, fig in figures:
        parts += [f"<h2>{title}</h2><div id='{fid}'></div>",
                  f"<script type='application/json' id='{fid}-json'>{_json(fig)}</script>",
                  f"<script>(function(){{var f=JSON.parse(document.getElementById('{fid}-json').textContent);"
                  f"Plotly.newPlot('{fid}',f.data,f.layout,{{{_CONFIG}}});}})();</script>"]
    parts += ["<h2>The front's designs</h2>", _front_table(sw, out_dir), "</body></html>"]
    write_atomic(os.path.join(out_dir, "report.html"), "\n".join(parts))
    return "report.html"
