"""Reports: every method on every split, as the paper's tables, plots, videos.

    from egokin import report
    src = report.load_source("data/d40")
    results = report.run_report("out/report", [src])
    report.register_method("my-method", factory)   # see report.methods

Modules: `methods` (the registry, `TakeInputs`, `Method`), `replay` (the
ground truth tracked by the UHC on C MuJoCo), `tables` (markdown / HTML),
`plots` (matplotlib Agg), `videos` (side-by-side mp4), `page` (HTML pages),
`runner` (`run_report`, `egokin report`).
"""

from egokin.report.methods import (Method, MethodUnavailable, TakeInputs,
                                   make_method, register_method,
                                   registered_methods)
from egokin.report.runner import ReportConfig, Source, load_source, run_report
from egokin.report.videos import VideoRecord, side_by_side_video

__all__ = ["Method", "MethodUnavailable", "ReportConfig", "Source",
           "TakeInputs", "VideoRecord", "load_source", "make_method",
           "register_method", "registered_methods", "run_report",
           "side_by_side_video"]
