"""Join fitted afterstate value networks of one agent into one copy whose search uses their mean.

Each member is a copy ``experiments/afterstate_fit.py`` wrote for the same agent (the same
source SHA-256: the networks were fitted to the same critic); members fitted to different targets
(the probe mean, the real next item) err differently, so their mean
(:class:`binpack.modules.afterstate.AfterstateEnsemble`) may order afterstates better than either.
The written copy is the first member's agent (actor and critic) with the ensemble; its ``fit``
lists each member's fit record. ``--out`` may be one of the members (all are read first).

    python experiments/afterstate_ensemble.py --members outputs/afterstate/zhao2-cut1-h0-216k.pt \
        outputs/afterstate/zhao2-cut1-72k.pt --out outputs/afterstate/zhao2-cut1-ensemble.pt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ensemble_of(paths: list[Path]):
    """(the :class:`~binpack.modules.afterstate.AfterstateEnsemble` of the copies at ``paths``,
    their fit records); a :class:`~binpack.checkpoint.CheckpointError` names a copy that carries
    no network or was fitted to another agent than the first."""
    from binpack.checkpoint import CheckpointError, afterstate_from_payload, load_checkpoint
    from binpack.modules.afterstate import AfterstateEnsemble

    members, fits = [], []
    for path in paths:
        payload = load_checkpoint(path)
        value = afterstate_from_payload(payload, path)
        fit = payload["afterstate"].get("fit", {})
        if fits and fit.get("source_sha256") != fits[0].get("source_sha256"):
            raise CheckpointError(f"{path}: fitted to agent {fit.get('source')} ({fit.get('source_sha256')}), "
                                  f"not {fits[0].get('source')} ({fits[0].get('source_sha256')}) as {paths[0]}")
        members.extend(value.members if isinstance(value, AfterstateEnsemble) else [value])
        fits.extend(fit["members"] if isinstance(value, AfterstateEnsemble) else [fit])
    return AfterstateEnsemble(members), fits


def main() -> None:
    from binpack.checkpoint import with_afterstate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=Path, nargs="+", required=True, help="fitted copies of one agent")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if len(args.members) < 2:
        parser.error("--members: give at least two fitted copies")
    ensemble, fits = ensemble_of(args.members)
    record = {"source": fits[0]["source"], "source_sha256": fits[0]["source_sha256"], "members": fits}
    with_afterstate(args.members[0], args.out, ensemble, record)
    print(json.dumps({"out": str(args.out), "members": [str(p) for p in args.members]}))


if __name__ == "__main__":
    main()
