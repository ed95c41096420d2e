"""Workstation tools that need the simulator: the full `vlfly` command line (`vlfly_tools.cli`),
the end-to-end demo, route recording and the demo's trajectory plot.

They sit apart from `companion` so the onboard app never imports `sitl`: this package may import
`companion`, `models`, `sitl` and `vlfly_common`, and none of them imports it
(scripts/check_imports.py checks both).
"""
