"""An interactive, self-contained HTML view of a plan and (optionally) a run of it.

``fieldplan view PLAN.json [RUN.json] -o VIEW.html`` writes one file that opens offline in
any browser: the page's script and style (package data files ``static/viewer.js`` and
``static/viewer.css``) are inlined, the data are embedded as compact float32 arrays, and a
content security policy forbids every network request.

- :func:`~fieldplan.viewer.data.read_plan`, :func:`~fieldplan.viewer.data.read_run`: read
  and check the files (one-line :class:`~fieldplan.errors.InputError` otherwise).
- :func:`~fieldplan.viewer.data.view_data`: what the page draws, packed.
- :func:`build_html`, :func:`write_view`: the page, and the file written atomically.

The viewer only reads plan and run files: it never imports the planner or the solver.
"""

from __future__ import annotations

from .data import load_view, read_plan, read_run, view_data
from .page import build_html, write_view

__all__ = ["build_html", "load_view", "read_plan", "read_run", "view_data", "write_view"]
