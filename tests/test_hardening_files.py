"""Issue 23, files from elsewhere, resume inputs and determinism: crafted policy files
(declared shapes, size limits, non-finite weights), a policy run at another N, stale
checkpoint temporaries, vecnormalize.json values, config.json/state.json types on
--resume, the seed range, byte-identical safetensors, a non-VecNormalize pickle,
--overwrite over symbolic links, and train.ppo on SIGTERM/SIGINT."""

from __future__ import annotations

import json
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("safetensors")

from colav_env.config import make_config  # noqa: E402
from train import artefacts as art  # noqa: E402
from train import evaluate as ev  # noqa: E402
from train import ppo  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TINY = ["--n-scenes", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
        "--max-cycles", "40", "--checkpoint-every", "256", "--threads", "1",
        "--no-progress-bar"]  # fmt: skip


def run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def one_line(stderr: str) -> str:
    """The single line a refused input must give (no traceback)."""
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A 512-agent-step two-agent run (checkpoints at 256 and 512), trained once."""
    out = tmp_path_factory.mktemp("ppo") / "run"
    res = run("-m", "train.ppo", "--timesteps", "512", "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture
def run_copy(trained, tmp_path) -> Path:
    dest = tmp_path / "run"
    shutil.copytree(trained, dest)
    return dest


def evaluate_cli(capsys, *args: str) -> tuple[int, str]:
    """``train.evaluate`` in this process: (exit code, stderr)."""
    code = ev.main(["--episodes", "2", "--no-progress", *args])
    return code, capsys.readouterr().err


def rewrite_policy(path: Path, *, meta: dict | None = None, tensors=None) -> None:
    """Rewrite a policy.safetensors with some metadata keys or tensors replaced."""
    from safetensors.torch import load, save

    data = path.read_bytes()
    old_tensors = load(data)
    n = int.from_bytes(data[:8], "little")
    old_meta = json.loads(data[8 : 8 + n])["__metadata__"]
    new_meta = {**old_meta, **{k: json.dumps(v) for k, v in (meta or {}).items()}}
    path.write_bytes(save(tensors if tensors is not None else old_tensors, new_meta))


@pytest.fixture
def no_building(monkeypatch):
    """Make building an SB3 policy fail loudly: a refusal must come before it."""
    from stable_baselines3.common import policies

    def refuse(*a, **k):
        raise AssertionError("ActorCriticPolicy was built before the file was checked")

    monkeypatch.setattr(policies.ActorCriticPolicy, "__init__", refuse)


# ------------------------------------------------------------------ 4. crafted policy files
def test_a_declared_huge_observation_layer_is_refused_before_anything_is_built(
    run_copy, no_building, capsys
):
    p = run_copy / art.POLICY_FILE
    rewrite_policy(p, meta={"obs_dim": 100_000_000})
    with pytest.raises(art.ArtefactError, match="obs_dim") as err:
        art.load_policy_file(p)
    assert str(p) in str(err.value) and "obs_dim 100,000,000" in str(err.value)
    code, stderr = evaluate_cli(capsys, "--policy", str(run_copy))
    assert code == 2
    line = one_line(stderr)
    assert str(p) in line and "obs_dim" in line


def test_a_declared_wide_net_arch_is_refused_before_anything_is_built(run_copy, no_building):
    p = run_copy / art.POLICY_FILE
    rewrite_policy(p, meta={"net_arch": [6000, 6000]})
    with pytest.raises(art.ArtefactError, match="net_arch") as err:
        art.load_policy_file(p)
    assert str(p) in str(err.value) and str(art.MAX_LAYER_WIDTH) in str(err.value)
    rewrite_policy(p, meta={"net_arch": [64, 64]})  # within the limits, not the tensors'
    with pytest.raises(art.ArtefactError, match=r"net_arch.*\(64, 9\)|\(64, 9\).*net_arch"):
        art.load_policy_file(p)
    rewrite_policy(p, meta={"net_arch": [1] * (art.MAX_LAYERS + 1)})
    with pytest.raises(art.ArtefactError, match=f"at most {art.MAX_LAYERS} layers"):
        art.load_policy_file(p)


def test_the_parameter_limit_is_checked_before_building(trained, no_building, monkeypatch):
    monkeypatch.setattr(art, "MAX_POLICY_PARAMETERS", 30_000)  # the file holds ~36,000
    with pytest.raises(art.ArtefactError, match="parameters.*limit of 30,000"):
        art.load_policy_file(trained / art.POLICY_FILE)


def test_train_ppo_refuses_a_net_arch_its_policy_file_could_not_hold():
    with pytest.raises(ValueError, match=f"--net-arch.*{art.MAX_LAYER_WIDTH}"):
        ppo.parse_args(["--net-arch", "6000", "6000", "--out", "/nonexistent/x"])
    with pytest.raises(ValueError, match="--net-arch.*parameters"):
        ppo.parse_args(["--net-arch", "4096", "4096", "--out", "/nonexistent/x"])


def test_tensors_of_another_shape_or_dtype_or_extra_are_refused(run_copy, no_building):
    import torch
    from safetensors.torch import load

    p = run_copy / art.POLICY_FILE
    good = load(p.read_bytes())
    for change, word in (
        ({"log_std": torch.zeros(3)}, "log_std"),
        ({"action_net.bias": torch.zeros(2, dtype=torch.float64)}, "float64"),
        ({"extra": torch.zeros(1)}, "extra"),
    ):
        rewrite_policy(p, tensors={**good, **change})
        with pytest.raises(art.ArtefactError, match=word):
            art.load_policy_file(p)
    missing = {k: v for k, v in good.items() if k != "value_net.bias"}
    rewrite_policy(p, tensors=missing)
    with pytest.raises(art.ArtefactError, match="value_net.bias"):
        art.load_policy_file(p)


def test_a_valid_policy_file_still_loads_and_acts_as_saved(trained):
    import torch

    pol = art.load_policy_file(trained / art.POLICY_FILE)
    from safetensors.torch import load

    saved = load((trained / art.POLICY_FILE).read_bytes())
    for k, v in pol.state_dict().items():
        assert torch.equal(v, saved[k]), k


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_one_line(value, run_copy, capsys):
    from safetensors.torch import load

    p = run_copy / art.POLICY_FILE
    tensors = load(p.read_bytes())
    tensors["mlp_extractor.policy_net.0.weight"][3, 1] = value
    rewrite_policy(p, tensors=tensors)
    code, stderr = evaluate_cli(capsys, "--policy", str(run_copy))
    assert code == 2
    line = one_line(stderr)
    assert str(p) in line and "mlp_extractor.policy_net.0.weight" in line
    assert "non-finite" in line


def test_resume_refuses_non_finite_checkpoint_tensors(run_copy):
    from safetensors.torch import load

    ck = run_copy / "checkpoints" / "step_512"
    p = ck / art.OPTIMIZER_FILE
    data = p.read_bytes()
    tensors = load(data)
    key = next(k for k in tensors if k.endswith("exp_avg"))
    tensors[key].view(-1)[0] = float("nan")
    n = int.from_bytes(data[:8], "little")
    from safetensors.torch import save

    p.write_bytes(save(tensors, json.loads(data[8 : 8 + n])["__metadata__"]))
    with pytest.raises(art.ArtefactError, match=f"{key}.*non-finite"):
        art.read_checkpoint(ck)


def test_an_oversized_file_is_refused_before_it_is_read(run_copy, monkeypatch):
    monkeypatch.setattr(art, "MAX_POLICY_PARAMETERS", 1000)
    with pytest.raises(art.ArtefactError, match="bytes.*larger than"):
        art.load_policy_file(run_copy / art.POLICY_FILE)


# ------------------------------------------------------------------ 5. another N
def test_a_two_agent_policy_at_three_agents_says_what_it_expects(trained, capsys):
    with pytest.raises(art.ArtefactError) as err:
        ev.load_policy(str(trained), make_config(n_agents=3), 0)
    msg = str(err.value)
    for word in ("9", "16", "--n-agents", "--obs-neighbours"):
        assert word in msg, (word, msg)
    code, stderr = evaluate_cli(capsys, "--policy", str(trained), "--n-agents", "3")
    assert code == 2
    line = one_line(stderr)
    assert "expects observations of 9" in line and "gives 16" in line
    assert "--n-agents 2" in line


def test_a_policy_with_another_action_size_is_refused(trained):
    # observations of 9 entries too (2 + 2·2 + a 3-agent one-hot), but one DOF
    config = make_config(n_dof=1, n_agents=3, obs_neighbours=2, agent_id=True)
    with pytest.raises(art.ArtefactError, match="actions of 2 entries.*1 DOF"):
        ev.load_policy(str(trained), config, 0)


# ------------------------------------------------------------------ 7. stale temporaries
def test_resume_removes_its_own_stale_checkpoint_temporaries_and_nothing_else(run_copy):
    ck = run_copy / "checkpoints"
    # what a SIGKILL inside save_checkpoint / atomic_write leaves, named as the writers do
    stale_dir = Path(tempfile.mkdtemp(prefix=".step_768.", suffix=".tmp", dir=ck))
    (stale_dir / art.POLICY_FILE).write_bytes(b"half a file")
    fd, stale_file = tempfile.mkstemp(prefix=".latest.json.", suffix=".tmp", dir=ck)
    os.close(fd)
    fd, stale_csv = tempfile.mkstemp(prefix=".progress.csv.", suffix=".tmp", dir=run_copy)
    os.close(fd)
    # look-alikes that are not ours
    foreign = [ck / ".step_768.tmp", ck / ".step_x.abcdefgh.tmp", ck / "notes.tmp",
               ck / ".step_768.abcdefgh.tmp.keep", run_copy / ".mine.abcdefgh.tmp"]  # fmt: skip
    for f in foreign:
        f.write_text("keep me")
    res = run("-m", "train.ppo", "--resume", str(run_copy), "--timesteps", "768")
    assert res.returncode == 0, res.stderr
    assert not stale_dir.exists() and not Path(stale_file).exists()
    assert not Path(stale_csv).exists()
    assert all(f.read_text() == "keep me" for f in foreign)
    assert "stale" in res.stderr and ".step_768." in res.stderr
    art.read_checkpoint(ck / "step_768")


def test_a_live_runs_temporaries_are_never_removed_by_a_second_process(run_copy, capsys):
    """The clean-up is safe only with one writer per run: train.ppo holds the run's lock."""
    from train.rundir import RunLock

    ck = run_copy / "checkpoints"
    live = Path(tempfile.mkdtemp(prefix=".step_768.", suffix=".tmp", dir=ck))
    with RunLock.for_dir(run_copy, prog="another train.ppo"):
        assert ppo.main(["--resume", str(run_copy), "--timesteps", "768"]) == 2
        line = one_line(capsys.readouterr().err)
        assert "in use" in line and str(run_copy) in line
    assert live.is_dir()  # the other run's checkpoint in the making is untouched
    assert not (run_copy / ".colav.lock").exists()


def test_a_checkpoint_moved_aside_by_an_interrupted_replace_is_put_back(run_copy):
    ck = run_copy / "checkpoints"
    # killed between save_checkpoint's two os.replace calls: step_512 sits in the .old dir
    old = Path(tempfile.mkdtemp(prefix=".step_512.", suffix=".old", dir=ck))
    os.replace(ck / "step_512", old / "step_512")
    tmp = Path(tempfile.mkdtemp(prefix=".step_512.", suffix=".tmp", dir=ck))
    removed = art.remove_stale_temporaries(ck)
    assert (ck / "step_512" / art.POLICY_FILE).is_file() and not old.exists()
    assert not tmp.exists() and {p.name for p in removed} == {old.name, tmp.name}
    art.read_checkpoint(ck / "step_512")


# ------------------------------------------------------------------ 11. vecnormalize.json
BAD_STATS = [
    ("obs_var", lambda v: [-1.0] + v[1:]),
    ("obs_var", lambda v: [float("nan")] + v[1:]),
    ("obs_mean", lambda v: [float("inf")] + v[1:]),
    ("obs_mean", lambda v: []),
    ("obs_var", lambda v: ["1"] + v[1:]),
    ("epsilon", lambda v: -1e-8),
    ("epsilon", lambda v: 0.0),
    ("clip_obs", lambda v: 0.0),
    ("clip_obs", lambda v: -10.0),
    ("clip_reward", lambda v: float("nan")),
    ("obs_count", lambda v: -512.0),
    ("ret_count", lambda v: float("inf")),
    ("ret_var", lambda v: -1.0),
    ("ret_mean", lambda v: float("nan")),
    ("gamma", lambda v: 1.5),
    ("gamma", lambda v: True),
    ("norm_obs", lambda v: 1),
]


@pytest.mark.parametrize("key, change", BAD_STATS, ids=[f"{k}-{i}" for i, (k, _) in
                                                       enumerate(BAD_STATS)])  # fmt: skip
def test_bad_statistics_values_name_the_file_and_the_field(key, change, run_copy):
    p = run_copy / art.NORMALIZER_FILE
    d = json.loads(p.read_text())
    d[key] = change(d[key])
    p.write_text(json.dumps(d))
    with pytest.raises(art.ArtefactError, match=key) as err:
        art.read_normalizer(p)
    assert str(err.value).startswith(str(p))


@pytest.mark.parametrize("literal", ["1" + "0" * 400, "1e400", "1" * 5000])
def test_an_overlong_epsilon_is_one_line(literal, run_copy, capsys):
    p = run_copy / art.NORMALIZER_FILE
    text = p.read_text()
    d = json.loads(text)
    p.write_text(text.replace(json.dumps(d["epsilon"]), literal, 1))
    code, stderr = evaluate_cli(capsys, "--policy", str(run_copy))
    assert code == 2
    line = one_line(stderr)
    assert str(p) in line
    assert len(line) < 400


@pytest.mark.parametrize("key, value", [("obs_var", -1.0), ("epsilon", -1e-8),
                                        ("clip_obs", 0.0)])  # fmt: skip
def test_evaluate_with_bad_statistics_is_one_line_naming_the_file(key, value, run_copy, capsys):
    p = run_copy / art.NORMALIZER_FILE
    d = json.loads(p.read_text())
    d[key] = [value] * len(d[key]) if isinstance(d[key], list) else value
    p.write_text(json.dumps(d))
    code, stderr = evaluate_cli(capsys, "--policy", str(run_copy))
    assert code == 2
    line = one_line(stderr)
    assert str(p) in line and key in line


def test_resume_refuses_a_negative_obs_count(run_copy, capsys):
    p = run_copy / "checkpoints" / "step_512" / art.NORMALIZER_FILE
    d = json.loads(p.read_text())
    d["obs_count"] = -512.0
    p.write_text(json.dumps(d))
    assert ppo.main(["--resume", str(run_copy), "--timesteps", "768"]) == 2
    line = one_line(capsys.readouterr().err)
    assert str(p) in line and "obs_count" in line
    assert not (run_copy / "checkpoints" / "step_768").exists()


# ------------------------------------------------------------------ 12. config.json/state.json
@pytest.mark.parametrize(
    "key, value",
    [("n_scenes", "16"), ("net_arch", [[128], [128]]), ("shield", "no"), ("seed", 1.5),
     ("learning_rate", "3e-4"), ("R", "5.5"), ("n_scenes", True), ("net_arch", 128),
     ("scenario", 3), ("n_scenes", 0), ("net_arch", [0, 128]), ("gamma", float("nan")),
     ("seed", -1), ("timesteps", "1024")],
)  # fmt: skip
def test_resume_validates_the_saved_args_like_cli_input(key, value, run_copy, capsys):
    cfg_path = run_copy / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["args"][key] = value
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(art.ArtefactError) as err:
        ppo.parse_args(["--resume", str(run_copy)])
    msg = str(err.value)
    assert msg.startswith(str(cfg_path)) and key.replace("_", "-") in msg.replace("_", "-")
    assert ppo.main(["--resume", str(run_copy)]) == 2
    line = one_line(capsys.readouterr().err)
    assert str(cfg_path) in line


def test_resume_refuses_args_that_are_not_an_object(run_copy):
    cfg_path = run_copy / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["args"] = list(cfg["args"])
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(art.ArtefactError, match="args"):
        ppo.parse_args(["--resume", str(run_copy)])


@pytest.mark.parametrize("key, value", [("num_timesteps", True), ("n_updates", False),
                                        ("wall_s", True), ("num_timesteps", 512.0)])  # fmt: skip
def test_state_json_types_are_checked(key, value, run_copy):
    p = run_copy / "checkpoints" / "step_512" / art.STATE_FILE
    d = json.loads(p.read_text())
    d[key] = value
    p.write_text(json.dumps(d))
    with pytest.raises(art.ArtefactError, match=key) as err:
        art.read_checkpoint(p.parent)
    assert str(err.value).startswith(str(p))


@pytest.mark.parametrize("seed", ["-1", "4294967296", "99999999999999999999"])
def test_a_seed_outside_numpys_range_is_refused_up_front(seed):
    with pytest.raises(ValueError, match=r"--seed.*\[0, 4294967295\]"):
        ppo.parse_args(["--seed", seed, "--out", "/nonexistent/x"])


def test_resumed_seeds_stay_in_range():
    assert ppo.segment_seed(4294967200, 0) == 4294967200
    assert ppo.segment_seed(4294967200, 1024) == (4294967200 + 1024) % 2**32
    assert ppo.segment_seed(5, 1024) == 5 + 1024  # unchanged wherever it was in range


def test_a_run_seeded_near_the_top_of_the_range_can_be_resumed(tmp_path, capsys):
    out = tmp_path / "run"
    assert ppo.main(["--seed", "4294967295", "--timesteps", "256", "--out", str(out),
                     *TINY, "--no-sb3-zip"]) == 0  # fmt: skip
    assert ppo.main(["--resume", str(out), "--timesteps", "512"]) == 0, capsys.readouterr().err
    assert json.loads((out / "checkpoints/latest.json").read_text())["num_timesteps"] == 512


# ------------------------------------------------------------------ 14. byte-identical files
def _shuffled(d: dict, rng: random.Random) -> dict:
    items = list(d.items())
    rng.shuffle(items)
    return dict(items)


def test_safetensors_bytes_do_not_depend_on_dict_order(tmp_path):
    import torch
    from safetensors.torch import load

    rng = random.Random(0)
    g = torch.Generator().manual_seed(0)
    tensors = {f"t{i}": torch.randn(3, i + 1, generator=g) for i in range(6)}
    tensors["half"] = torch.zeros(4, dtype=torch.float64)
    meta = {"format": art.FORMAT, **{f"key_{c}": json.dumps(i) for i, c in enumerate("qwertyu")}}
    written = []
    for i in range(20):
        p = tmp_path / f"{i}.safetensors"
        art._write_safetensors(p, _shuffled(tensors, rng), _shuffled(meta, rng))
        written.append(p.read_bytes())
    assert all(w == written[0] for w in written[1:])
    back = load(written[0])
    assert back.keys() == tensors.keys()
    for k, v in tensors.items():
        assert torch.equal(back[k], v)
    got, got_meta = art._read_safetensors(tmp_path / "0.safetensors", "test file")
    assert got_meta == meta and got.keys() == tensors.keys()
    assert (8 + int.from_bytes(written[0][:8], "little")) % 8 == 0  # data stays aligned


def test_the_same_policy_and_optimizer_give_the_same_bytes(trained, tmp_path):
    pol = art.load_policy_file(trained / art.POLICY_FILE)
    pol.optimizer.load_state_dict(art.read_checkpoint(trained / "checkpoints/step_512").optimizer)
    assert pol.optimizer.state_dict()["state"]  # Adam's moments: tensors to write
    for i in range(8):
        art.save_policy(tmp_path / f"p{i}.safetensors", pol, net_arch=[128, 128])
        art._save_optimizer(tmp_path / f"o{i}.safetensors", pol.optimizer)
    for stem in ("p", "o"):
        first = (tmp_path / f"{stem}0.safetensors").read_bytes()
        assert all((tmp_path / f"{stem}{i}.safetensors").read_bytes() == first
                   for i in range(1, 8))  # fmt: skip


# ------------------------------------------------------------------ 13. smaller ones
@pytest.mark.parametrize("payload", [{"not": "a VecNormalize"}, [1, 2, 3], 42])
def test_trust_pickle_with_a_pickle_that_is_not_a_vecnormalize(payload, run_copy, capsys):
    (run_copy / "vecnormalize.pkl").write_bytes(pickle.dumps(payload))
    code, stderr = evaluate_cli(capsys, "--policy", str(run_copy / "model.zip"),
                                "--trust-pickle")  # fmt: skip
    assert code == 2
    line = one_line(stderr)
    assert str(run_copy / "vecnormalize.pkl") in line and "VecNormalize" in line
    assert type(payload).__name__ in line


def test_trust_pickle_zip_at_another_n_says_what_it_expects(trained, capsys):
    code, stderr = evaluate_cli(capsys, "--policy", str(trained / "model.zip"), "--trust-pickle",
                                "--n-agents", "3")  # fmt: skip
    assert code == 2
    line = one_line(stderr)
    assert "expects observations of 9" in line and "gives 16" in line


@pytest.mark.parametrize("name", ["checkpoints", "tb"])
def test_overwrite_refuses_a_symlinked_output_directory(name, run_copy, tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    shutil.move(str(run_copy / name), elsewhere)
    (run_copy / name).symlink_to(elsewhere, target_is_directory=True)
    before = sorted(p.name for p in elsewhere.rglob("*"))
    assert before
    code = ppo.main(["--out", str(run_copy), "--overwrite", "--timesteps", "256", *TINY])
    assert code == 2
    line = one_line(capsys.readouterr().err)
    assert str(run_copy / name) in line and "symbolic link" in line
    assert sorted(p.name for p in elsewhere.rglob("*")) == before  # nothing deleted there
    assert (run_copy / "config.json").is_file()  # nor here


def test_overwrite_unlinks_a_dangling_or_file_symlink_without_following_it(run_copy, tmp_path):
    target = tmp_path / "precious.png"
    target.write_bytes(b"precious")
    (run_copy / "learning_curves.png").unlink()
    (run_copy / "learning_curves.png").symlink_to(target)
    shutil.rmtree(run_copy / "tb")
    (run_copy / "tb").symlink_to(tmp_path / "gone")  # dangling
    with pytest.raises(ValueError, match="tb.*symbolic link"):
        ppo.parse_args(["--out", str(run_copy), "--overwrite", *TINY])
    (run_copy / "tb").unlink()
    assert ppo.main(["--out", str(run_copy), "--overwrite", "--timesteps", "256", *TINY,
                     "--no-sb3-zip"]) == 0  # fmt: skip
    assert target.read_bytes() == b"precious"
    assert not (run_copy / "learning_curves.png").is_symlink()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_train_ppo_on_a_signal_says_what_was_kept_and_how_to_resume(signum, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "train.ppo", "--timesteps", "100000000", "--out", str(out),
         *TINY, "--no-sb3-zip"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,  # its own process group: only the signal sent here reaches it
    )  # fmt: skip
    latest = out / "checkpoints" / art.LATEST_FILE
    try:
        while not latest.is_file():
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, err
    line = one_line(err)
    kept = json.loads(latest.read_text())["checkpoint"]
    assert signal.Signals(signum).name in line
    assert str(out / "checkpoints" / kept) in line
    assert f"--resume {out}" in line
    args = ppo.parse_args(["--resume", str(out)])
    assert Path(args.resume) == out / "checkpoints" / kept
