"""The Foxglove layout shipped for a swarmd run (``deploy/foxglove/swarmd.json``), built with foxglove-sdk's layout
types from the view's topics (agent/view.py): the 3D scene, coverage and separation, the planner's and the NMPC's
timings, and the events. ``python -m swarm.layout > deploy/foxglove/swarmd.json`` rewrites the shipped file;
``tests/swarm/test_view.py`` checks that it is this one."""

from __future__ import annotations

import json


def layout_json() -> str:
    import foxglove.layouts as fl

    def plot(title: str, fields: list[str]) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"/metrics.{f}") for f in fields], show_legend=True, x_axis_val="timestamp"))

    scene = fl.ThreeDeePanel(title="swarm", config=fl.ThreeDeeConfig(follow_tf="world", fixed_frame="world"))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=plot("coverage and ground-truth separation (m)",
                                                ["goals_covered", "separation_now_m", "separation_min_m"])),
        fl.SplitItem(proportion=1, content=plot("timings (ms, medians over the vehicles)",
                                                ["comm_delay_ms_p50", "round_ms_p50", "nmpc_ms_p50"])),
        fl.SplitItem(proportion=1, content=fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/events"))),
    ])
    lay = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene), fl.SplitItem(proportion=1, content=right)]))
    return json.dumps(json.loads(lay.to_json()), indent=1) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
