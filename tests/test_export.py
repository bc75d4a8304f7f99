"""The exported controller (torch.export .pt2 loaded back, and ONNX through onnxruntime) gives the TorchRL
policy's deterministic actions over whole episodes, with the recurrent state carried explicitly by the caller."""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl.checkpoints import make_method_env, make_models
from dobnet_trl.export import main
from dobnet_trl.models.export import ControllerStep, controller_from_actor, load_exported

try:
    import onnxruntime  # noqa: F401

    HAVE_ORT = True
except ImportError:
    HAVE_ORT = False

EPISODE = 200


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _rollout(make_cfg, method, extra=(), num_envs=2, steps=EPISODE + 30, seed=0):
    """A TorchRL rollout under DETERMINISTIC exploration: one whole 200-step episode and the start of the next
    (auto-reset inside the rollout), with random (untrained) weights; plus a checkpoint-like dict."""
    cfg = make_cfg(f"+method={method}", f"env.num_envs={num_envs}", "logger=none", *extra)
    torch.manual_seed(seed)
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    env = make_method_env(cfg, actor=actor)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(steps, actor, break_when_any_done=False)
    checkpoint = {"cfg": OmegaConf.to_container(cfg, resolve=True), "method": method, "frames": 0,
                  "actor": actor.state_dict(), "critic": critic.state_dict()}
    return cfg, env, actor, td, checkpoint


def _replay(step_fn, td, input_names, hidden_sizes, reset=True):
    """Feed the rollout's observations through step(*inputs, *hiddens); zero the state at episode starts."""
    n, steps = td.batch_size
    hiddens = [torch.zeros(n, h) for h in hidden_sizes]
    actions, states = [], []
    for t in range(steps):
        if reset:
            start = td["is_init"][:, t]  # the caller's job: zeros at an episode start
            hiddens = [torch.where(start, 0.0, h) for h in hiddens]
        out = step_fn(*[td[k][:, t] for k in input_names], *hiddens)
        actions.append(torch.as_tensor(out[0]))
        hiddens = [torch.as_tensor(h) for h in out[1:]]
        states.append(hiddens)
    return torch.stack(actions, 1), states


@pytest.mark.heavy
@pytest.mark.parametrize("method,extra", [
    ("dobnet_n64", ()), ("ra2c_xu", ()), ("a2c", ()),
    ("dobnet_n64", ("method.distribution=tanh_normal",)),
    ("ra2c_xu", ("method.distribution=tanh_normal", "method.loc_bound=3.0"))])
def test_exported_controller_matches_torchrl_policy_over_an_episode(make_cfg, tmp_path, method, extra):
    cfg, env, actor, td, checkpoint = _rollout(make_cfg, method, extra)
    assert td["is_init"][:, 0].all() and td["is_init"][:, EPISODE].all()  # a whole episode, then a new one
    assert td["next", "truncated"][:, EPISODE - 1].all()
    path = tmp_path / "ckpt.pt"
    torch.save(checkpoint, path)
    out, onnx_path = tmp_path / "controller.pt2", tmp_path / "controller.onnx"
    assert main([str(path), "--out", str(out)] + (["--onnx", str(onnx_path)] if HAVE_ORT else [])) == 0

    module, info = load_exported(out)
    names = [i["name"] for i in info["inputs"]]
    step = controller_from_actor(actor, env)
    hidden_sizes = [h for _, h in step.actor.hidden_shapes]
    assert names == step.input_names + step.hidden_names
    assert info["method"] == method and info["action_high"] == list(cfg.env.u_max)
    assert info["action_distribution"] == ("tanh_normal" if extra else "normal")
    if method == "dobnet_n64":
        assert names == ["observation", "prev_action", "observer_hidden", "dynamics_hidden"]
        assert hidden_sizes == [64, 64]

    ref = td["action"]
    assert ref.abs().max() > 1.0  # the untrained policy acts: a non-trivial comparison
    with torch.no_grad():
        # the plain module with nn.GRU is bit-identical to the TorchRL policy
        exact, _ = _replay(ControllerStep(actor, cell=False), td, step.input_names, hidden_sizes)
        assert torch.equal(exact, ref)
        # the exported program (written-out GRU step), read back from the .pt2
        got, states = _replay(module, td, step.input_names, hidden_sizes)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-4)
    for k, key in enumerate(step.hidden_names):  # the state it returns is the policy's next hidden state
        torch.testing.assert_close(torch.stack([s[k] for s in states], 1), td["next", key].squeeze(-2),
                                   rtol=1e-5, atol=1e-5)
    if HAVE_ORT:
        import onnx

        from dobnet_trl.models.export import onnx_session

        session = onnx_session(onnx_path)
        run = lambda *xs: session.run(None, {n: x.numpy() for n, x in zip(names, xs)})  # noqa: E731
        got_onnx, _ = _replay(run, td, step.input_names, hidden_sizes)
        torch.testing.assert_close(got_onnx, ref, rtol=1e-4, atol=1e-3)
        meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
        assert json.loads(meta["controller.json"])["inputs"] == info["inputs"]
    if hidden_sizes:
        # the recurrent state matters: not resetting it at the episode start changes the next episode's actions
        with torch.no_grad():
            stale, _ = _replay(ControllerStep(actor, cell=False), td, step.input_names, hidden_sizes, reset=False)
        assert not torch.allclose(stale[:, EPISODE:], ref[:, EPISODE:], atol=1e-3)
        torch.testing.assert_close(stale[:, :EPISODE], ref[:, :EPISODE])


@pytest.mark.parametrize("extra", [(), ("method.distribution=tanh_normal",),
                                   ("method.distribution=tanh_normal", "method.loc_bound=3.0")])
def test_deterministic_action_is_torchrl_deterministic_sample(make_cfg, extra):
    """ExplorationType.DETERMINISTIC = each head's deterministic_sample (Gaussian: its mean; TanhNormal: the Normal's
    mean through SafeTanh, clamped at 1 - resolution, and the affine map to +-u_max), also where the network
    saturates."""
    from tensordict import TensorDict

    cfg = make_cfg("+method=a2c", "env.num_envs=1", "logger=none", *extra)
    torch.manual_seed(0)
    env = make_method_env(cfg)
    actor, _ = make_models(cfg, env)
    with torch.no_grad():  # large weights: pre-tanh locations far out, the saturated regime
        for p in actor.parameters():
            p.mul_(20.0)
    step = controller_from_actor(actor, env, cell=False)
    obs = torch.randn(64, 6) * torch.logspace(-2, 1, 64).unsqueeze(-1)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        ref = actor(TensorDict({"observation": obs}, batch_size=[64]))["action"]
        (got,) = step(obs)
    assert torch.equal(got, ref)
    u_max = torch.tensor(list(cfg.env.u_max))
    assert (got.abs() > 0.99 * u_max).any() and (got.abs() <= u_max).all()  # saturated, inside the limits
    if extra:  # SafeTanh never reaches the bound exactly
        assert (got.abs() < u_max).all()


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
def test_exported_program_has_a_dynamic_batch(make_cfg, tmp_path):
    from dobnet_trl.models.export import export_program

    cfg = make_cfg("+method=dobnet_n64", "env.num_envs=1", "logger=none")
    torch.manual_seed(0)
    env = make_method_env(cfg)
    actor, _ = make_models(cfg, env)
    step = controller_from_actor(actor, env)
    export_program(step, tmp_path / "c.pt2")
    module, _ = load_exported(tmp_path / "c.pt2")
    gen = torch.Generator().manual_seed(1)
    for batch in (1, 5):
        args = [torch.randn(t.shape, generator=gen) for t in step.example_inputs(batch)]
        with torch.no_grad():
            for a, b in zip(module(*args), step(*args)):
                assert a.shape[0] == batch
                torch.testing.assert_close(a, b)


def test_export_refuses_non_learned_methods(make_cfg, tmp_path):
    from dobnet_trl.models.export import controller_from_checkpoint

    cfg = make_cfg("+method=rise", "env.num_envs=1")
    with pytest.raises(ValueError, match="only learned methods"):
        controller_from_checkpoint({"cfg": OmegaConf.to_container(cfg, resolve=True), "actor": {}})


@pytest.mark.parametrize("method,extra", [("dobnet_n64", ()), ("a2c", ()),
                                          ("ra2c_xu", ("method.distribution=tanh_normal",))])
def test_fast_policy_collects_the_same_batches_as_the_torchrl_actor(make_cfg, method, extra):
    """FastPolicy (the proposed collector policy): same seed, two collectors, bit-identical batches on every key it
    writes and on what the env returns; also under DETERMINISTIC exploration."""
    from torchrl.collectors import Collector

    from dobnet_trl.models.plain_actor import FastPolicy

    cfg = make_cfg(f"+method={method}", "env.num_envs=3", "env.max_steps=7", "logger=none", *extra)
    batches = []
    for fast in (False, True):
        torch.manual_seed(0)
        env = make_method_env(cfg)
        actor, _ = make_models(cfg, env)
        policy = FastPolicy(actor) if fast else actor
        collector = Collector(env, policy, frames_per_batch=3 * 20, total_frames=3 * 20 * 2)
        batches.append([b.clone() for b in collector])
        collector.shutdown()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            batches[-1].append(env.rollout(12, policy, break_when_any_done=False))
    keys = set(FastPolicy(actor).out_keys) | {"observation", "prev_action", "is_init", ("next", "reward"),
                                              ("next", "observation"), ("next", "done")}
    for a, b in zip(*batches):
        for key in keys:
            assert torch.equal(a[key], b[key]), key
    assert batches[0][1]["is_init"][:, 1:].any()  # resets inside the batch were exercised


@pytest.mark.parametrize("method", ["dobnet_n64", "hwa2c_xu"])
def test_training_env_takes_the_lean_path_with_the_same_batches(make_cfg, method):
    """make_method_env's env (primers + ResetRNGRecorder) steps through LeanTransformedEnv's fast path, also with
    the recurrent policy's ("next", hidden) preset, and collects exactly what TorchRL's own TransformedEnv path
    collects from the same seed (resets inside the batch included)."""
    from torchrl.collectors import Collector
    from torchrl.envs import TransformedEnv

    from dobnet_trl.models.plain_actor import FastPolicy

    cfg = make_cfg(f"+method={method}", "env.num_envs=3", "env.max_steps=7", "logger=none")
    batches = []
    for lean in (True, False):
        torch.manual_seed(0)
        env = make_method_env(cfg)
        assert env._lean()
        if not lean:  # the same base env and transforms under TorchRL's generic step
            env = TransformedEnv(env.base_env, env.transform.clone())
        actor, _ = make_models(cfg, env)
        collector = Collector(env, FastPolicy(actor), frames_per_batch=3 * 20, total_frames=3 * 20 * 2,
                              track_traj_ids=False)
        batches.append([b.clone() for b in collector])
        collector.shutdown()
    for a, b in zip(*batches):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), key
    b = batches[0][1]
    assert b["is_init"][:, 1:].any()
    h_keys = [k for k in b.keys() if str(k).endswith("_hidden")]
    assert bool(h_keys) == (method == "dobnet_n64")
    # the hidden state the policy wrote at step t is the one it reads at step t + 1 (the preset survived the
    # primer), and zero where step t + 1 starts a new episode
    for key in h_keys:
        written, read = b["next", key][:, :-1], b[key][:, 1:]
        starts = b["is_init"][:, 1:].reshape(*read.shape[:2], 1, 1)
        assert torch.equal(read, torch.where(starts, 0.0, written)), key
        assert written.abs().sum() > 0


def _checkpoint_file(make_cfg, tmp_path, name="final.pt"):
    from dobnet_trl.checkpoints import save_checkpoint

    *_, checkpoint = _rollout(make_cfg, "a2c", steps=1)
    path = tmp_path / name
    save_checkpoint(path, checkpoint)
    return path


def test_export_never_writes_over_the_checkpoint_it_reads(make_cfg, tmp_path, capsys):
    """`export run/final.pt --out run/final.pt` once replaced the checkpoint by the .pt2 (issue 30, item 1)."""
    ckpt = _checkpoint_file(make_cfg, tmp_path)
    before = ckpt.read_bytes()
    for argv in ([str(ckpt), "--out", str(ckpt)], [str(ckpt), "--out", str(ckpt), "--force"],
                 [str(tmp_path), "--out", str(ckpt), "--force"],  # the run folder names the same final.pt
                 [str(ckpt), "--out", str(tmp_path / "c.pt2"), "--onnx", str(ckpt), "--force"]):
        assert main(argv) == 1
        assert "is the checkpoint being exported" in capsys.readouterr().err
    other = tmp_path / "checkpoint_000000003200.pt"
    other.write_bytes(before)
    assert main([str(ckpt), "--out", str(other), "--force"]) == 1
    assert "never replaces one" in capsys.readouterr().err
    assert ckpt.read_bytes() == before and other.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint_000000003200.pt", "final.pt"]


def test_export_replaces_an_existing_file_only_with_force(make_cfg, tmp_path, capsys):
    ckpt = _checkpoint_file(make_cfg, tmp_path)
    out = tmp_path / "controller.pt2"
    out.write_text("an earlier export")
    assert main([str(ckpt), "--out", str(out)]) == 1
    assert f"{out} exists" in capsys.readouterr().err and out.read_text() == "an earlier export"
    assert main([str(ckpt), "--out", str(out), "--force"]) == 0
    module, info = load_exported(out)
    assert info["method"] == "a2c"
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # staged, then renamed: no temporary left
    assert main([str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.pt2")]) == 1
    assert "no checkpoint at" in capsys.readouterr().err
