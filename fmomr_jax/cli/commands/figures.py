"""``fmomr figures``: regenerate Figs. 6-15, Table 4, the claims of Sec. 5 and the sensitivity table."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("figures", help="reproduce the paper's Figs. 6-15, Table 4 and claims")
    p.add_argument("--out", metavar="DIR", default="figures",
                   help="output folder (default: ./figures)")
    p.add_argument("--t-final", dest="t_final", type=float, default=10.0, metavar="S",
                   help="simulated horizon in seconds (default 10, the paper's figure span)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one value in every run, e.g. limits.twist=3 (repeatable)")
    p.add_argument("--no-sensitivity", dest="sensitivity", action="store_false",
                   help="skip sensitivity.md (the batched runs over limits and baseline gains)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import ConfigError, parse_set

    if not args.t_final > 0:
        raise ConfigError(f"--t-final = {args.t_final} is out of range: allowed t_final > 0")
    sets = [parse_set(s) for s in args.sets]
    from ...paper import claims as paper

    paper.scenario("clean", "ptc", args.t_final, sets=sets)  # validate before anything compiles

    from ...paper.figures import write_all

    written = write_all(args.out, args.t_final, sets, with_sensitivity=args.sensitivity)
    print(f"wrote {len(written)} files to {args.out}: " + ", ".join(p.name for p in written))
    return 0
