"""tools/cluster: the Slurm render script submits an array and a verify job that, run as Slurm runs them
(a stand-in sbatch that executes each array task with Slurm's variables), render and verify the dataset;
the Kubernetes manifests are Indexed Jobs whose --num-shards is their completions."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from common.configtools import to_dict

REPO = Path(__file__).resolve().parents[2]
CLUSTER = REPO / "tools" / "cluster"

FAKE_SBATCH = '''#!{python}
"""sbatch for tests: runs an --array job's tasks one after another with Slurm's array variables, or a
plain job once; --dependency is satisfied because jobs run in submission order."""
import os, subprocess, sys
opts, args = {{}}, sys.argv[1:]
for a in args:
    if a.startswith("--") and "=" in a:
        k, v = a[2:].split("=", 1)
        opts[k] = v
i = args.index("--wrap") if "--wrap" in args else None
wrap = args[i + 1] if i is not None else opts["wrap"]
log = open(os.environ["FAKE_SBATCH_LOG"], "a")
log.write(" ".join(args) + "\\n")
tasks = [None]
if "array" in opts:
    lo, hi = map(int, opts["array"].split("-"))
    tasks = list(range(lo, hi + 1))
for t in tasks:
    env = dict(os.environ)
    if t is not None:
        env.update(SLURM_ARRAY_TASK_ID=str(t), SLURM_ARRAY_TASK_COUNT=str(len(tasks)),
                   SLURM_ARRAY_TASK_MIN=str(tasks[0]), SLURM_ARRAY_TASK_MAX=str(tasks[-1]))
    out = opts.get("output", "/dev/null").replace("%a", str(t))
    with open(out, "w") as fh:
        rc = subprocess.run(["bash", "-c", wrap], env=env, stdout=fh, stderr=subprocess.STDOUT).returncode
    if rc:
        sys.exit(f"task {{t}} failed with {{rc}}")
print("4242;cluster")
'''


def test_slurm_render_script_renders_and_verifies(tiny_config, tiny_dataset, tmp_path, frame_files):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    sbatch = bin_dir / "sbatch"
    sbatch.write_text(FAKE_SBATCH.format(python=sys.executable))
    sbatch.chmod(0o755)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"data": to_dict(tiny_config)}))
    out = tmp_path / "slurm"
    env = {"PATH": f"{bin_dir}:/usr/bin:/bin", "FAKE_SBATCH_LOG": str(tmp_path / "sbatch.log"), "HOME": str(tmp_path)}
    proc = subprocess.run(["bash", str(CLUSTER / "slurm_render.sh"), str(cfg), str(out), "2", "--partition=cpu"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "render array 4242 (2 tasks), verify job 4242" in proc.stdout
    submitted = (tmp_path / "sbatch.log").read_text().splitlines()
    assert "--array=0-1" in submitted[0] and "--partition=cpu" in submitted[0]
    assert "--dependency=afterany:4242" in submitted[1]
    assert frame_files(out) == frame_files(tiny_dataset)
    assert (out / "manifests" / "train_shard-0001-of-0002.json").is_file()
    verify_log = (out / "slurm-logs" / "verify.log").read_text()
    assert "complete" in verify_log and "checksum sha256:" in verify_log and "INCOMPLETE" not in verify_log


def test_slurm_render_script_usage():
    proc = subprocess.run(["bash", str(CLUSTER / "slurm_render.sh"), "only-one-arg"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.startswith("usage:")


def test_kubernetes_manifests_are_indexed_and_consistent():
    render = yaml.safe_load((CLUSTER / "k8s_render_job.yaml").read_text())
    verify = yaml.safe_load((CLUSTER / "k8s_verify_job.yaml").read_text())
    spec = render["spec"]
    assert render["kind"] == verify["kind"] == "Job" and spec["completionMode"] == "Indexed"
    cmd = spec["template"]["spec"]["containers"][0]["command"]
    vcmd = verify["spec"]["template"]["spec"]["containers"][0]["command"]
    assert cmd[:2] == [".venv/bin/datagen", "render"] and cmd[cmd.index("--shard") + 1] == "auto"
    assert int(cmd[cmd.index("--num-shards") + 1]) == spec["completions"]
    assert vcmd[:2] == [".venv/bin/datagen", "verify"]
    for flag in ("--config", "--out", "--num-shards"):
        assert vcmd[vcmd.index(flag) + 1] == cmd[cmd.index(flag) + 1], flag
    assert (REPO / cmd[cmd.index("--config") + 1]).is_file()
    # the commands parse with the real CLI
    from datagen.cli import build_parser

    for c in (cmd, vcmd):
        build_parser().parse_args(c[1:])
