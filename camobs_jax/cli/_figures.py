"""``camobs-jax figures [--out paper_figs] [--estimators a,b]``: Figs 3-8 and the claims files."""

from __future__ import annotations

from ._io import check_output_dir


def register(sub):
    from .._claims import DEFAULT_ESTIMATORS, ESTIMATOR_PRESETS

    p = sub.add_parser("figures", help="regenerate the paper's Figs 3-8 and the claims files")
    p.add_argument("--out", default="paper_figs", help="output folder (default paper_figs)")
    p.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS),
                   help=f"comma-separated estimators to draw, from: {', '.join(ESTIMATOR_PRESETS)} "
                        f"(default {','.join(DEFAULT_ESTIMATORS)})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_main)


def _main(args) -> int:
    from .._figures import paper_figures

    check_output_dir(args.out)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    from .._claims import ESTIMATOR_PRESETS, check_estimator
    from .._errors import CamobsInputError

    if not names:
        raise CamobsInputError(f"--estimators {args.estimators!r} names no estimator; give a comma-separated list "
                               f"from: {', '.join(ESTIMATOR_PRESETS)}")
    for n in names:
        check_estimator(n, "--estimators")
    res = paper_figures(args.out, names, progress=not args.no_progress)
    print(f"wrote Figs 3-8, claims.json and CLAIMS.md to {res.out_dir}/ ({res.held}/{len(res.claims)} claim checks "
          f"hold; {res.seconds:.1f} s)")
    return 0
