"""Study records: an inference copied into a records folder and back re-clusters on a fresh
folder without a new stage 1; a record is never overwritten."""

from __future__ import annotations

import json

import pytest
from conftest import ROOT, TOY_SPEC, write_spec

from posetsearch.api import infer
from posetsearch.running.records import record_inference, restore_inference
from posetsearch.spec import load_spec


@pytest.mark.slow  # re-clusters or replays real runs
def test_a_recorded_inference_reclusters_from_its_record_alone(tmp_path):
    spec = load_spec(write_spec(tmp_path, TOY_SPEC))
    first_dir, records, fresh = tmp_path / "first", tmp_path / "records", tmp_path / "fresh"
    first = infer(spec, out=first_dir, workers=1, quiet=True)
    copied = record_inference(first_dir, records)
    kept = sorted(p.relative_to(records).as_posix() for p in records.rglob("*") if p.is_file())
    assert copied == len(kept) and "traces/run_0/series.csv" in kept
    assert not any(name.endswith((".pt", ".png", ".lock")) for name in kept)  # small files only
    assert record_inference(first_dir, records) == 0  # written once

    assert restore_inference(records, fresh) == copied
    restored_at = (fresh / "traces/run_0/series.csv").stat().st_mtime_ns
    again = load_spec(write_spec(tmp_path, TOY_SPEC), overrides=["cluster.elbow=explained"])
    second = infer(again, out=fresh, workers=1, quiet=True, resume=True)
    data = json.loads((fresh / "structure.json").read_text())
    assert data["clustering"]["elbow"] == "explained"  # clustered again, with the new option
    assert [r.steps for r in second.runs] == [r.steps for r in first.runs]  # no new stage 1
    assert (fresh / "traces/run_0/series.csv").stat().st_mtime_ns == restored_at  # untouched
    assert second.structure.levels == first.structure.levels


@pytest.mark.slow  # re-clusters or replays real runs
def test_clustering_again_replaces_the_assessment_but_never_the_measurements(tmp_path):
    spec = load_spec(write_spec(tmp_path, TOY_SPEC))
    folder, records = tmp_path / "inf", tmp_path / "records"
    infer(spec, out=folder, workers=1, quiet=True)
    record_inference(folder, records)
    series = (records / "traces/run_0/series.csv").read_bytes()
    again = load_spec(write_spec(tmp_path, TOY_SPEC), overrides=["cluster.elbow=explained"])
    infer(again, out=folder, workers=1, quiet=True, resume=True)
    record_inference(folder, records)  # not reassessed: the first assessment stays
    assert json.loads((records / "structure.json").read_text())["clustering"]["elbow"] != (
        "explained"
    )
    (folder / "traces/run_0/series.csv").write_text("tampered")
    record_inference(folder, records, reassessed=True)
    assert json.loads((records / "structure.json").read_text())["clustering"]["elbow"] == (
        "explained"
    )
    assert (records / "traces/run_0/series.csv").read_bytes() == series


@pytest.mark.slow  # re-clusters or replays real runs
def test_an_unfinished_inference_records_its_finished_runs_and_resumes_from_them(tmp_path):
    """Records are written once, so a run still going must not leave half its series there;
    carried to a new machine, the partial record resumes: the finished runs are read back
    and only the unfinished one runs again."""
    import shutil

    spec = load_spec(write_spec(tmp_path, TOY_SPEC))
    done, records, fresh = tmp_path / "done", tmp_path / "records", tmp_path / "fresh"
    first = infer(spec, out=done, workers=1, quiet=True)
    going = tmp_path / "going"  # the same inference caught with its last run unfinished
    shutil.copytree(done, going)
    (going / "structure.json").unlink()
    last = sorted((going / "traces").glob("run_*"))[-1].name
    (going / "traces" / last / "summary.json").unlink()
    record_inference(going, records)
    kept = sorted(p.relative_to(records).as_posix() for p in records.rglob("*") if p.is_file())
    assert "spec.resolved.yaml" in kept and "traces/run_0/series.csv" in kept
    assert not any(k.startswith(f"traces/{last}/") for k in kept)
    assert "structure.json" not in kept and "series_mean.csv" not in kept
    # the header written at the start travels with it, so the resumed folder has one
    assert "provenance.json" in kept

    restore_inference(records, fresh)
    series = (fresh / "traces" / "run_0" / "series.csv").read_bytes()
    second = infer(spec, out=fresh, workers=1, quiet=True, resume=True)
    assert (fresh / "traces" / "run_0" / "series.csv").read_bytes() == series  # not rerun
    assert [r.steps for r in second.runs] == [r.steps for r in first.runs]  # same seeds
    record_inference(fresh, records)  # finished: the rest follows, nothing recorded twice
    assert (records / "traces" / last / "series.csv").read_bytes() == (
        done / "traces" / last / "series.csv"
    ).read_bytes()
    assert json.loads((records / "structure.json").read_text())["levels"]
    assert (fresh / "provenance.json").read_bytes() == (done / "provenance.json").read_bytes()


def _finished_run(work, label="parallel", seed=1):
    run = work / "runs" / label / f"seed_{seed}"
    run.mkdir(parents=True)
    (run / "summary.json").write_text("{}")
    (run / "curve.csv").write_text("episode,step,return\n")
    return run


def test_a_run_file_linked_elsewhere_is_refused_not_copied_into_the_records(tmp_path):
    import pytest
    from conftest import load_benchmark

    from posetsearch.errors import RunFolderError

    figure8 = load_benchmark("reproduce_figure8")
    work, records = tmp_path / "work", tmp_path / "records"
    run = _finished_run(work)
    secret = tmp_path / "secret.txt"
    secret.write_text("not a record")
    (run / "curve.csv").unlink()
    (run / "curve.csv").symlink_to(secret)
    with pytest.raises(RunFolderError, match="symbolic link") as raised:
        figure8.record(work, records)
    assert raised.value.where.endswith("curve.csv")
    assert not any(p.read_text() == "not a record" for p in records.rglob("*") if p.is_file())


def test_a_records_folder_linked_elsewhere_is_refused_and_nothing_written_outside(tmp_path):
    import pytest
    from conftest import load_benchmark

    from posetsearch.errors import RunFolderError

    figure8 = load_benchmark("reproduce_figure8")
    work, records, outside = tmp_path / "work", tmp_path / "records", tmp_path / "outside"
    _finished_run(work)
    outside.mkdir()
    records.mkdir()
    (records / "seeds").symlink_to(outside)
    with pytest.raises(RunFolderError, match="symbolic link"):
        figure8.record(work, records)
    assert list(outside.iterdir()) == []
    traces = tmp_path / "inference"
    (traces / "traces" / "run_0").mkdir(parents=True)
    (traces / "spec.resolved.yaml").write_text("x: 1\n")
    (outside / "series.csv").write_text("planted")
    (traces / "traces" / "run_0" / "series.csv").symlink_to(outside / "series.csv")
    (traces / "traces" / "run_0" / "summary.json").write_text("{}")
    with pytest.raises(RunFolderError, match="symbolic link"):
        record_inference(traces, tmp_path / "inference-records")


def test_a_summary_of_an_earlier_build_reads_its_step_guard_by_todays_name(tmp_path):
    from posetsearch.running.summaries import ProbeRunSummary

    # a shipped record written when the guard was called "budget" and repeated in hit_budget
    old = ROOT / "benchmarks/results/figure8/walker/infer/traces/run_1/summary.json"
    raw = json.loads(old.read_text())
    assert raw["stopped_by"] == "budget" and raw["hit_budget"] is True
    summary = ProbeRunSummary.read(old)
    assert summary.stopped_by == "step_guard" and summary.at_step_guard
    again = tmp_path / "summary.json"
    again.write_text(json.dumps(summary.to_json()))
    assert "hit_budget" not in json.loads(again.read_text())
    assert ProbeRunSummary.read(again) == summary


@pytest.mark.slow  # clusters two shipped records
@pytest.mark.parametrize("seed", [22, 23])
def test_a_shipped_record_names_its_commit_and_reclusters_to_its_own_file(seed):
    from posetsearch.clustering.cluster import infer_from_runs
    from posetsearch.probing.run_files import read_series
    from posetsearch.running.records import clustered_spec

    record = ROOT / f"benchmarks/results/table5-joint/HalfCheetah-v5/q/seed_{seed}"
    kept = json.loads((record / "structure.json").read_text())
    source = kept["provenance"]["source"]
    assert len(source["commit"]) == 40 and source["dirty"] is False
    spec = clustered_spec(record)
    names = [m["name"] for m in kept["modules"]]
    runs = sorted(record.glob("traces/run_*/series.csv"))
    assert len(runs) == len(kept["provenance"]["runs"]) == spec.probe.runs
    series = [read_series(path, names) for path in runs]
    clustering, *_ = infer_from_runs(series, spec.cluster, spec.seed, spec.highest_u_on_top)
    assert [[names[i] for i in level] for level in clustering.levels] == kept["levels"]


def test_a_study_record_of_one_seed_renders_its_values_and_no_interval_or_p(tmp_path):
    """The shipped 1M-step study cut to its first HalfCheetah-v5 seed: its tables give that
    seed's values, the total-steps view a row that says it needs a second seed, and the
    README's block no paired difference (it once read the total-steps row as one)."""
    import shutil

    from conftest import load_benchmark

    figure8, docs = load_benchmark("reproduce_figure8"), load_benchmark("update_docs")
    study = tmp_path / "figure8-1m"
    shutil.copytree(ROOT / "benchmarks" / "results" / "figure8-1m", study)
    seeds = study / "halfcheetah" / "seeds"
    first = min(p.name for p in (seeds / "parallel").iterdir())
    for later in (p for p in seeds.glob("*/seed_*") if p.name != first):
        shutil.rmtree(later)
    assert figure8.main(["--render", "--out", str(study)]) == 0
    text = (study / "figure8.md").read_text()
    total = text.split("### Total steps")[1]
    assert "| inferred |" in total and "needs 2 seeds" in total
    assert "| best eval | p |" not in text  # no paired table with one seed
    readme, _ = docs.figure8_blocks(str(study))  # an absolute folder: the copy
    assert "paired by seed" not in readme and "needs 2 seeds" in readme


@pytest.mark.parametrize(
    ("record", "overrides", "refused_for"),
    [
        ("HalfCheetah-v5/q/seed_11", [], None),  # the 1M study's own: another seed is fine
        ("HalfCheetah-v5/q/seed_11", ["agent.lr=0.001"], "agent.lr"),
        ("Hopper-v5/q/seed_11", [], "env.id"),
    ],
)
def test_a_study_adopts_a_recorded_inference_only_when_made_under_its_settings(
    record, overrides, refused_for, tmp_path
):
    from conftest import load_benchmark

    from posetsearch.errors import PosetsearchError

    figure8 = load_benchmark("reproduce_figure8")
    spec = load_spec(ROOT / "specs/halfcheetah.yaml", overrides=overrides)
    folder = ROOT / "benchmarks/results/table5" / record
    records, infer_dir = tmp_path / "records", tmp_path / "work" / "infer"
    if refused_for is None:
        figure8.adopt_inference(folder, spec, records, infer_dir)
        adopted = json.loads((records / "inferred_from.json").read_text())
        assert adopted["levels"] == json.loads((folder / "structure.json").read_text())["levels"]
        assert (infer_dir / "structure.json").read_bytes() == (
            folder / "structure.json"
        ).read_bytes()
        return
    with pytest.raises(PosetsearchError, match=refused_for):
        figure8.adopt_inference(folder, spec, records, infer_dir)
    assert not records.exists() and not infer_dir.exists()
