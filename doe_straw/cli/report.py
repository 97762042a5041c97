"""``doe-straw report CAMPAIGN.yaml [--out DIR] [--store PATH] [--no-pile]``: the HTML report.

Writes ``DIR/index.html`` (one page, inline CSS, no scripts), its figures as PNG files and
every table as CSV into ``DIR`` (default: ``<campaign>_report`` beside the campaign file),
from the campaign's run store, and prints the path of the page.  The angle-of-repose figure
re-runs one lifting-cylinder verification run on the backend the campaign ran on
(``--no-pile`` skips it; its positions are cached in ``DIR``).  See
:mod:`doe_straw.report.html` for the contents.

Exit code 0 when the report was written (also when steps failed: the report shows them),
1 when the campaign file does not validate or its store does not exist.
"""

from __future__ import annotations

import sys
from pathlib import Path

PROG = "doe-straw"


def register(subparsers) -> None:
    """Add the ``report`` subcommand to ``subparsers`` (an argparse subparsers action)."""
    p = subparsers.add_parser(
        "report", help="write the HTML report of a campaign (figures as PNG, tables as CSV)",
        description="Write an HTML report of a campaign from its run store: per step the design and "
                    "responses, the fit and its statistics (ANOVA for response surfaces), the calibrated "
                    "values with a figure, the verification statistics; the calibrated-parameter table and "
                    "the angle-of-repose figure of a verification pile. Tables are also written as CSV.")
    p.add_argument("campaign", metavar="CAMPAIGN.yaml")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default: <campaign>_report beside the campaign file)")
    p.add_argument("--store", metavar="PATH", help="SQLite store (default: the campaign's)")
    p.add_argument("--no-pile", action="store_true",
                   help="do not re-run a verification pile for the angle-of-repose figure")
    p.set_defaults(func=cmd_report)


def cmd_report(args) -> int:
    """``doe-straw report``: write the report; print its path and the step states."""
    from ..campaign import CampaignConfigError, load_campaign
    from ..report import load_report_data
    from ..report.html import build_report

    try:
        campaign = load_campaign(args.campaign)
    except CampaignConfigError as exc:
        for problem in exc.problems:
            print(f"{PROG}: error: {problem.render()}", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else Path(args.campaign).with_name(Path(args.campaign).stem + "_report")
    data = load_report_data(campaign, args.store)
    index = build_report(data, out, pile=not args.no_pile, log=lambda line: print(line, flush=True))
    states = {}
    for sd in data.steps:
        states[sd.state] = states.get(sd.state, 0) + 1
    shown = ", ".join(f"{n} {s}" for s, n in states.items())
    print(f"report of campaign {campaign.name} ({shown}): {index}")
    return 0
