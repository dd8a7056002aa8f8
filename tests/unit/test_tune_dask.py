"""companion tune on a real two-worker Dask cluster on loopback, with an SQLite Optuna study.

Small on purpose: 2 s runs, 2 Monte-Carlo conditions, a handful of trials. What it checks is the
machinery the issue asks for (the --scheduler path, both workers used, the study stored and
resumable, the gain file's provenance), not the quality of the gains.
"""
from __future__ import annotations

import datetime
import json
import re

import pytest

optuna = pytest.importorskip("optuna")
distributed = pytest.importorskip("distributed")

from companion import config, tune  # noqa: E402


@pytest.fixture(scope="module")
def two_workers():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", scheduler_port=0,
                                       dashboard_address="127.0.0.1:0")
    try:
        yield cluster
    finally:
        cluster.close()


def _args(scheduler, storage, trials, out=None):
    a = ["--vehicle", "paper", "--trials", str(trials), "--conditions", "2", "--duration", "2",
         "--batch", "3", "--scheduler", scheduler, "--storage", storage, "--no-progress"]
    return a + (["--out", str(out)] if out else [])


def test_a_two_worker_cluster_tunes_a_stored_resumable_study_and_writes_its_provenance(
        two_workers, tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'studies.sqlite3'}"
    out = tmp_path / "gains"
    addr = two_workers.scheduler_address
    assert addr.startswith("tcp://127.0.0.1:")
    # WHEN the paper vehicle is tuned (frequency-designed FOPID, S-plane term searched) through
    # --scheduler on the two-worker cluster
    assert tune.main(_args(addr, storage, 4, out)) == 0
    # THEN the storage holds the S-plane study with its 4 completed trials and its best
    names = [s.study_name for s in optuna.get_all_study_summaries(storage)]
    (name,) = [n for n in names if n.startswith("paper-splane-")]
    study = optuna.load_study(study_name=name, storage=storage)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 4
    best = study.best_trial
    assert best.value == min(t.value for t in done)
    # AND both workers of the cluster evaluated trials
    used = set().union(*(t.user_attrs["workers"] for t in done))
    assert used == set(two_workers.scheduler_info["workers"])
    # AND the conditions are recorded with the study (seeded: drawn again, they are the same)
    conds, _ = tune.mc_set("paper", 2, tune.MC_SEED, 2.0)
    assert study.user_attrs["conditions"] == json.loads(json.dumps(conds))
    # AND the written fopid-splane.yaml loads, holds the best trial's S-plane term on exactly the
    # frequency-designed FOPID (the fairness rule), and says where it came from
    text = (out / "fopid-splane.yaml").read_text(encoding="utf-8")
    g = config.load_gains(out / "fopid-splane.yaml")["position"]
    fopid = config.load_gains(out / "fopid.yaml")["position"]
    for k in ("kp", "ki", "kd", "lam", "mu"):
        assert g[k] == fopid[k] == config.load_gains("fopid")["position"][k]
    for k in ("k1", "k2", "ks"):
        assert g[k] == pytest.approx(best.params[k], rel=1e-3)
    assert f"study '{name}' in {storage}" in text
    assert "Budget: 4 trials x 2 Monte-Carlo conditions" in text
    assert re.search(r"Cost: .* = %.4f " % best.value, text)
    assert datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d") in text
    # AND the paper vehicle is tuned on the paper's loop, the outer-loop options off, and says so
    assert study.user_attrs["companion"]["outer_loop"] == {"mode": "off"}
    assert "# Outer-loop options: off" in text
    # WHEN the same command is run again with a larger budget
    first = [(t.number, t.params, t.value) for t in done]
    assert tune.main(_args(addr, storage, 6)) == 0
    # THEN it resumes the same study: the first four trials kept, two more completed
    study = optuna.load_study(study_name=name, storage=storage)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 6
    assert [(t.number, t.params, t.value) for t in done[:4]] == first
    assert "4 of 6 trials done" in capsys.readouterr().out


def test_the_benchmark_gets_the_same_result_on_one_and_two_workers(capsys):
    # WHEN the benchmark runs a tiny budget on local clusters of 1 and 2 workers
    assert tune.main(["--bench", "--bench-workers", "1,2", "--trials", "4", "--conditions", "2",
                      "--duration", "1", "--batch", "3", "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    runs = r["runs"]
    # THEN each run used the workers it was given (speed is reported, never asserted here)
    assert [x["workers"] for x in runs] == [1, 2]
    assert [x["workers_used"] for x in runs] == [1, 2]
    # AND the search is independent of how many workers evaluated it: the same best
    assert r["same_result"] and runs[0]["best_cost"] == runs[1]["best_cost"]
    assert all(x["wall_s"] > 0 and x["worker_cpu_s"] > 0 and "load average" in x["load_before"]
               for x in runs)


def test_the_search_starts_from_the_shipped_gains_and_costs_them_as_the_held_out_check_does(
        two_workers, tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'studies.sqlite3'}"
    addr = two_workers.scheduler_address
    common = ["--vehicle", "z410", "--conditions", "2", "--duration", "2", "--scheduler", addr,
              "--no-progress"]
    # WHEN the Z410 is tuned (the three studies, PID and S-plane term searched) with a tiny budget
    # (the FOPID study kept to its trial 0, the shipped FOPID, so that the S-plane study's trial 0
    # is the shipped file itself: with the outer-loop options on, the FOPID study's start point
    # beats the shipped FOPID on these 2 s runs and the S-plane term would be tried on it)
    assert tune.main(common + ["--trials", "2", "--stage-trials", "fopid=1", "--batch", "2",
                               "--storage", storage, "--out", str(tmp_path / "gains")]) == 0
    # AND the shipped gain files are costed by the held-out check on the same Monte-Carlo set
    capsys.readouterr()
    assert tune.main(common + ["--evaluate", "z410-pid,z410-fopid,z410-fopid-splane",
                               "--json"]) == 0
    held = {r["gains"]: r["cost"] for r in
            json.loads(capsys.readouterr().out.strip().splitlines()[-1])["results"]}
    studies = {s.study_name.split("-")[1]: s.study_name
               for s in optuna.get_all_study_summaries(storage)}
    assert set(studies) == {"fopid", "pid", "splane"}
    for stage, name in (("fopid", "z410-fopid"), ("pid", "z410-pid"),
                        ("splane", "z410-fopid-splane")):
        study = optuna.load_study(study_name=studies[stage], storage=storage)
        first = study.trials[0]
        shipped = config.load_gains(name)["position"]
        # THEN each study's first trial is the shipped file's parameters
        assert first.params == {k: float(shipped[k]) for k in first.params}, stage
        # AND its cost is exactly what the held-out check gives the shipped file on that set
        assert first.value == held[name], stage
        # AND the best of the study is at most that
        assert study.best_value <= first.value
        # AND the study simulated the flight service's outer-loop options (configs/companion.yaml)
        ol = study.user_attrs["companion"]["outer_loop"]
        assert ol["mode"] == "shipped" and ol["settings"] == "configs/companion.yaml", stage
        assert ol["simulated"]["force_observer"] and ol["simulated"]["lag_compensation"], stage
    # AND the written file says what the shipped gains cost in the search
    text = (tmp_path / "gains" / "z410-fopid-splane.yaml").read_text(encoding="utf-8")
    assert "# Outer-loop options: shipped (configs/companion.yaml outer_loop): force observer, " \
           "lag compensation simulated" in text
    assert re.search(r"# Trial #0 was the S-plane term shipped before this run, on this FOPID, "
                     r"cost %.4f" % held["z410-fopid-splane"], text)
