"""Export: the deployable policy is the undistilled architecture, parameter for parameter."""

from __future__ import annotations

from pathlib import Path

from harness.models.policy import QwenGR00T


def export_policy(source: str | Path, out: str | Path) -> Path:
    """Read a training checkpoint folder, write the deployable policy (projector dropped)."""
    from harness.errors import ThawError
    from harness.io import read_json_file
    from harness.models.normalization import copy_normalization

    if Path(out).resolve() == Path(source).resolve():
        raise ThawError(f"export would overwrite its source '{source}' (and drop its projector); "
                        "write the deployable policy to another folder")
    target = Path(out)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        # re-exporting the same checkpoint replaces its export; anything else there is another artefact
        prior = read_json_file(target / "policy.json", "policy metadata") if (target / "policy.json").is_file() else {}
        if prior.get("exported_from") != str(Path(source).resolve()):
            raise ThawError(f"export target '{out}' already holds {'another policy' if prior else 'other files'}; "
                            "export to a new or empty folder (or remove that one)")
    policy = QwenGR00T.from_pretrained(source)
    meta = read_json_file(Path(source) / "policy.json", "policy metadata")
    # an imported checkpoint stays what it is: its provenance travels with every copy
    provenance = {k: meta[k] for k in ("source", "imported") if k in meta}
    from harness.io import atomic_dir

    with atomic_dir(out) as tmp:  # a failed export (a full disk) leaves no half policy behind
        policy.save_pretrained(tmp, deploy=True, extra={"exported_from": str(Path(source).resolve()), **provenance})
        copy_normalization(source, tmp)  # the deployed policy un-normalises its actions with these
    return Path(out)
