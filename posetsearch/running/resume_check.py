"""Whether a run folder may be resumed with this spec: the one check ``infer``, ``train`` and
``compare`` make before continuing an earlier run (apart from the run-folder helpers, which
the engine's checkpoints use without the spec's models)."""

from __future__ import annotations

from pathlib import Path

import yaml

from posetsearch.errors import RunFolderError
from posetsearch.spec import Spec


def check_resumable(
    spec: Spec,
    out_dir: Path,
    resume: bool,
    started: bool,
    what: str,
    may_differ: frozenset[str] = frozenset(),
    may_grow: frozenset[str] = frozenset(),
) -> Spec | None:
    """Refuse to overwrite an earlier run (``started``), or to resume one made from another
    spec; ``what`` names the kind of run in the messages. ``may_differ`` names the top-level
    spec sections (or ``section.field``) the resumed work does not depend on (an inference's
    clustering, say); ``may_grow`` the ``section.field`` numbers that may rise on a resume
    (an inference's ``probe.runs``: the runs it has are the first runs of the larger one).
    Returns the saved spec when resuming, else None."""
    saved = out_dir / "spec.resolved.yaml"
    if not resume:
        if started:
            raise RunFolderError(
                f"holds an earlier {what}; pass --resume to continue it, or choose another --out",
                where=f"--out {out_dir}",
            )
        return None
    if not saved.exists():
        raise RunFolderError(
            "nothing to resume here (no spec.resolved.yaml)", where=f"--out {out_dir}"
        )

    try:  # through the current model, so fields added since then take their defaults
        before = Spec.model_validate(yaml.safe_load(saved.read_text(encoding="utf-8")))
    except Exception as exc:
        raise RunFolderError(
            f"its spec.resolved.yaml no longer validates ({type(exc).__name__}); start a new "
            f"{what}",
            where=f"--resume {out_dir}",
        ) from None
    saved_spec, before = before, before.model_dump(mode="json")
    now = spec.model_dump(mode="json")
    for path in may_grow:
        section, field = path.split(".", 1)
        was, asked = before[section][field], now[section][field]
        if asked < was:
            raise RunFolderError(
                f"{path} is {asked}, fewer than the {was} this {what} started with; it may "
                "only grow on a resume (or start a new --out)",
                where=f"--resume {out_dir}",
            )
        before[section].pop(field)
        now[section].pop(field)
    free = may_differ | {"log", "executor", "ray_address"}  # where or how logged: same result
    for path in (f for f in free if "." in f):  # a field of a section ("probe.x")
        section, field = path.split(".", 1)
        for dumped in (before, now):
            if isinstance(dumped.get(section), dict):
                dumped[section].pop(field, None)
    changed = sorted(
        k for k in set(before) | set(now) if before.get(k) != now.get(k) and k not in free
    )
    if changed:
        raise RunFolderError(
            f"the spec differs from the one this {what} started with (in {', '.join(changed)}); "
            "resume with the same spec and overrides",
            where=f"--resume {out_dir}",
        )
    return saved_spec
