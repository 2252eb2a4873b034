"""Soak benchmark: one long episode in MJX and MuJoCo C, and the memory of repeated eval batches.

``python -m brachx.bench soak [--swings 200] [--controller pd_nominal|gail|gail@DIR]
[--batch 1] [--batches 20] [--out FILE]``

Three parts (``--parts``, default all), all on the eval job's setup
(``configs/eval.py`` through :class:`brachx.eval.runner.Runner`: the grasp regressor,
the eval gains and success test, a row of ``swings + 3`` bars):

* ``bars``: what the bar row costs.  The same episode program at 6 bars and at
  ``swings + 3`` bars (MJX, ``--batch`` episodes, steps/s of two warm chunks), and the bare
  MuJoCo C physics of both models (``mujoco.rollout``, hold torques) as the reference.
* ``episode``: ``--swings`` swings in a row on the nominal robot (eval scale 0: nominal
  robot and start).  MJX runs ``jit(vmap(scan(env.step)))`` over ``--chunk-steps`` steps
  per call with the state carried between calls (memory stays bounded, a progress bar
  shows the steps), until every swing is decided or every episode has ended.  The
  reference in the same process is the same environment, controller and per-swing metrics
  over MuJoCo C physics (:class:`CPhysicsEnv`: ``mj_step`` through an ordered
  ``io_callback``, one episode).  Printed per simulator: successful swings, the first
  failure (swing and cause), faults, simulated and wall-clock seconds, steps/s, and the
  grip slip (mean of the per-swing maximum over the hold check) of the first and last
  10 swings.
* ``memory``: ``--batches`` consecutive calls of :meth:`Runner.cell` (``--mem-episodes``
  perturbed robots x 1 swing, scale 1, one compiled rollout) and the resident memory
  (VmRSS, after ``gc.collect()``) after each.  The growth from batch 2 to the last batch
  (after compilation) per batch must stay within ``--max-growth`` MiB (default 5):
  otherwise the command exits 1.

``--out FILE`` writes every number as JSON.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import resource
import time
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental import io_callback
from mujoco import mjx
from tqdm import tqdm

from brachx.bench.sim import c_steps_per_second
from brachx.control import grasp, plans
from brachx.envs import brachiation as E
from brachx.envs.episodes import EpisodeSetup
from brachx.eval.runner import Runner
from brachx.learn import gail
from brachx.robot import mjcf
from brachx.robot.perturb import sample_robots
from brachx.utils.configs import load_config
from brachx.utils.files import write_json_atomic
from brachx.utils.paths import CONFIGS_DIR

MAX_GROWTH_MIB = 5.0  # default limit of the sustained RSS growth per eval batch [MiB]
TREND = 10  # swings at each end of the episode for the slip trend [-]


def rss_mib() -> float:
    """Resident memory of this process [MiB] (VmRSS; the peak from ``resource`` elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def eval_config(swings: int, episodes: int, controller: str, bar_count: int | None = None):
    """``configs/eval.py`` with the soak's sizes (``episodes`` in one chunk)."""
    c = load_config(CONFIGS_DIR / "eval.py")
    c.swings, c.episodes, c.chunk = swings, episodes, episodes
    c.controllers, c.scales = controller, "0"
    if bar_count is not None:
        c.bar_count = bar_count
    return c


class CPhysicsEnv(E.BrachiationEnv):
    """The brachiation environment stepping MuJoCo C instead of MJX (one episode, no vmap).

    The controller and the per-swing metrics are the jitted :meth:`step` of the base
    class; only :meth:`physics` differs: ``mj_step`` of a host-side ``MjData`` (float64)
    through an ordered ``io_callback``, returning qpos, qvel and the site positions as
    float32.  :meth:`start` sets the C state to an episode's first state.
    """

    def __init__(self, m: mujoco.MjModel, setup: EpisodeSetup) -> None:
        super().__init__(m, setup.spec, setup.grasp_fn, cfg=setup.base)
        self.d = mujoco.MjData(m)

    def start(self, s: E.State) -> E.State:
        """Put the C state at ``s``'s qpos (at rest) and give ``s`` the C site positions."""
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[:] = np.asarray(s.data.qpos, np.float64)
        mujoco.mj_forward(self.m, self.d)
        sx = jnp.asarray(self.d.site_xpos, jnp.float32)
        return s._replace(data=s.data.replace(site_xpos=sx))

    def _c_step(self, ctrl: np.ndarray):
        self.d.ctrl[:] = ctrl
        mujoco.mj_step(self.m, self.d)
        f = np.float32
        return self.d.qpos.astype(f), self.d.qvel.astype(f), self.d.site_xpos.astype(f)

    def physics(self, mx: mjx.Model, d: mjx.Data) -> mjx.Data:
        del mx  # the MuJoCo C model is self.m
        shapes = tuple(
            jax.ShapeDtypeStruct(a.shape, jnp.float32) for a in (d.qpos, d.qvel, d.site_xpos)
        )
        qpos, qvel, sx = io_callback(self._c_step, shapes, d.ctrl, ordered=True)
        return d.replace(qpos=qpos, qvel=qvel, site_xpos=sx)


def swing_policy(runner: Runner, controller: str, cfgs: list) -> tuple[Any, Any]:
    """(policy(pp, obs, ctrl), per-episode parameters pp with a leading episode axis)."""
    if controller == "pd_nominal":
        return plans.pd_policy(runner.gains), plans.nominal_references(
            runner.nominal_ref, len(cfgs)
        )
    return runner.gail(controller), jnp.asarray(gail.contexts(cfgs), jnp.float32)


class Program:
    """Compiled reset and ``chunk_steps``-step continuation of one environment's episodes.

    ``batched``: ``vmap`` over the leading axis of ``q0``, the model's ``axes`` and ``pp``;
    otherwise one episode (``q0`` (2,), ``pp`` without episode axis, as :class:`CPhysicsEnv`
    needs).
    """

    def __init__(self, env, policy, pp, gains, mx, axes, q0, chunk_steps: int, batched: bool):
        self.env, self.gains = env, gains
        self.chunk_steps, self.batched = int(chunk_steps), batched
        self.params = E.EnvParams(mx, jnp.asarray(q0, jnp.float32))
        self.pp = pp

        def reset(p):
            return env.reset(jax.random.key(0), p, gains)

        def chunk(p, pp_, s):
            def one(s, _):
                a = policy(pp_, env.observe(s), s.ctrl)
                return env.step(p, gains, s, a), None

            return jax.lax.scan(one, s, None, length=self.chunk_steps)[0]

        if batched:
            pax = E.EnvParams(axes, 0)
            reset, chunk = jax.vmap(reset, in_axes=(pax,)), jax.vmap(chunk, in_axes=(pax, 0, 0))
        t0 = time.perf_counter()
        self._reset = jax.jit(reset)
        s0 = self._reset(self.params)
        if isinstance(env, CPhysicsEnv):
            s0 = env.start(s0)
        self._chunk = jax.jit(chunk).lower(self.params, pp, s0).compile()
        self.compile_s = time.perf_counter() - t0

    def reset(self) -> E.State:
        s = self._reset(self.params)
        return self.env.start(s) if isinstance(self.env, CPhysicsEnv) else s

    def chunk(self, s: E.State) -> E.State:
        return jax.block_until_ready(self._chunk(self.params, self.pp, s))


def chunk_rate(prog: Program, n_chunks: int = 2) -> float:
    """Env-steps/s of ``n_chunks`` chunks after one warm-up chunk (all from a reset)."""
    s = prog.chunk(prog.reset())
    t0 = time.perf_counter()
    for _ in range(n_chunks):
        s = prog.chunk(s)
    n = s.steps.size  # episodes in the batch
    return n * n_chunks * prog.chunk_steps / (time.perf_counter() - t0)


def run_episode(prog: Program, n_swings: int, label: str) -> dict[str, Any]:
    """Run ``prog``'s episodes until every one of the first ``n_swings`` swings is decided,
    every episode has ended, or ``steps_for(n_swings)`` steps; the per-episode numbers."""
    env = prog.env
    max_steps = E.steps_for(n_swings, prog.gains, env.spec, env.dt)
    n_chunks = math.ceil(max_steps / prog.chunk_steps)
    s = prog.reset()
    t0 = time.perf_counter()
    bar = tqdm(total=n_chunks * prog.chunk_steps, unit="step", unit_scale=True, desc=label)
    for _ in range(n_chunks):
        s = prog.chunk(s)
        decided = np.asarray(s.stats.decided).reshape(-1, n_swings + 1)[:, :n_swings]
        bar.update(prog.chunk_steps)
        bar.set_postfix_str(f"swings decided {int(decided.sum(axis=1).min())}/{n_swings}")
        if decided.all() or bool(np.asarray(s.done).all()):
            break
    bar.close()
    wall = time.perf_counter() - t0
    s = E.finalize(s)
    st = jax.tree.map(lambda a: np.asarray(a).reshape((-1,) + a.shape[prog.batched :]), s.stats)
    steps = int(np.asarray(s.steps).reshape(-1)[0])
    eps = [episode_numbers(st, i, n_swings) for i in range(st.success.shape[0])]
    first = eps[0]
    same = all(
        np.array_equal(st.success[i], st.success[0]) and np.allclose(st.slip[i], st.slip[0])
        for i in range(len(eps))
    )
    return {
        **first,
        "episodes": len(eps),
        "episodes_agree": bool(same),
        "swings_ok_per_episode": [e["swings_ok"] for e in eps],
        "faults": int(np.asarray(s.fault).sum()),
        "steps": steps,
        "simulated_s": steps * env.dt,
        "wall_s": wall,
        "compile_s": prog.compile_s,
        "steps_per_s": len(eps) * steps / wall,
    }


def episode_numbers(st: E.SwingStats, i: int, n: int) -> dict[str, Any]:
    """Outcome of episode ``i`` over its first ``n`` swings."""
    ok = st.success[i, :n].astype(bool)
    bad = np.flatnonzero(~ok)
    first = int(bad[0]) if bad.size else n
    cause = E.CAUSES[int(st.cause[i, first])] if bad.size else "none"
    if bad.size and not st.started[i, first]:
        cause = "not reached"
    checked = st.decided[i, :n].astype(bool) & st.caught[i, :n].astype(bool)
    slip = 1e3 * st.slip[i, :n][checked]
    roll = np.degrees(st.slip_roll[i, :n][checked])
    k = min(TREND, slip.size // 2)
    causes = {c: int(((st.cause[i, :n] == j) & ~ok).sum()) for j, c in enumerate(E.CAUSES) if j}
    return {
        "swings": n,
        "swings_ok": int(ok.sum()),
        "swings_before_first_failure": first,
        "first_failure_cause": cause,
        "causes": causes,
        "slip_first_mm": float(slip[:k].mean()) if k else float("nan"),
        "slip_last_mm": float(slip[-k:].mean()) if k else float("nan"),
        "slip_max_mm": float(slip.max()) if slip.size else float("nan"),
        "slip_roll_first_deg": float(roll[:k].mean()) if k else float("nan"),
        "slip_roll_last_deg": float(roll[-k:].mean()) if k else float("nan"),
        "trend_swings": k,
        "success_per_swing": ok.astype(int).tolist(),
    }


def mjx_program(runner: Runner, setup: EpisodeSetup, controller: str, batch: int, chunk: int):
    """The MJX program of ``batch`` nominal episodes (eval scale 0) on ``setup``'s bar row."""
    cell = setup.cell(batch, 0.0, int(runner.config.seed), angles_only=True)
    policy, pp = swing_policy(runner, controller, cell.cfgs)
    return Program(cell.env, policy, pp, setup.gains, cell.mx, cell.axes, cell.q0, chunk, True)


def c_program(runner: Runner, controller: str, chunk: int) -> Program:
    """The MuJoCo C program of one nominal episode on the runner's bar row."""
    setup = runner.setup
    cfgs, q0, _ = sample_robots(1, 0.0, int(runner.config.seed), setup.base, angles_only=True)
    m = mjcf.build_full_model(cfgs[0])
    E.seat_old_bar(m, cfgs[0], q0[0])
    policy, pp = swing_policy(runner, controller, cfgs)
    pp0 = jax.tree.map(lambda a: a[0], pp)
    env = CPhysicsEnv(m, setup)
    return Program(env, policy, pp0, setup.gains, mjx.put_model(m), None, q0[0], chunk, False)


def c_bare_rate(bar_count: int, base) -> float:
    """Bare MuJoCo C physics of the full model with ``bar_count`` bars [steps/s]."""
    cfg = base.replace(bar_count=bar_count)
    m = mjcf.build_full_model(cfg)
    d = mujoco.MjData(m)
    d.qpos[:] = grasp.closed_start_qpos(cfg)
    mujoco.mj_forward(m, d)
    return c_steps_per_second(m, d.qpos.copy(), np.asarray(grasp.hold_policy(m)(m, d)), 4000)


def bar_cost(runner: Runner, long_prog: Program, controller: str, batch: int, chunk: int):
    """Steps/s of the episode program and of the bare C physics at 6 and at the full row."""
    setup = runner.setup
    n_full = int(setup.base.bar_count)
    short = EpisodeSetup(setup.base.replace(bar_count=6), setup.spec, setup.gains, setup.grasp_fn)
    rows = []
    for bars, prog in ((6, None), (n_full, long_prog)):
        prog = prog or mjx_program(runner, short, controller, batch, chunk)
        rows.append(
            {
                "bars": bars,
                "mjx_steps_per_s": chunk_rate(prog),
                "mjx_compile_s": prog.compile_s,
                "c_bare_steps_per_s": c_bare_rate(bars, setup.base),
            }
        )
    return rows


def memory(controller: str, batches: int, episodes: int) -> dict[str, Any]:
    """RSS after each of ``batches`` eval cells of ``episodes`` x 1 swing at scale 1."""
    runner = Runner(eval_config(1, episodes, controller))
    rows = []
    rss0 = rss_mib()
    for i in tqdm(range(batches), unit="batch", desc="memory"):
        t0 = time.perf_counter()
        summary = runner.cell(controller, 1.0)
        wall = time.perf_counter() - t0
        gc.collect()
        rows.append(
            {
                "batch": i + 1,
                "rss_mib": rss_mib(),
                "wall_s": wall,
                "swing_success": summary["swing_success"][0],
                "faults": summary["faults"],
            }
        )
    rss = np.array([r["rss_mib"] for r in rows])
    b = 1 if batches >= 2 else 0  # batch 2: after compilation
    growth = float(rss[-1] - rss[b])
    per = growth / max(1, batches - 1 - b)
    slope = float(np.polyfit(np.arange(b, batches), rss[b:], 1)[0]) if batches - b >= 2 else 0.0
    return {
        "episodes_per_batch": episodes,
        "swings": 1,
        "rss_before_mib": rss0,
        "rows": rows,
        "growth_mib": growth,
        "growth_mib_per_batch": per,
        "fit_slope_mib_per_batch": slope,
        "from_batch": b + 1,
        "to_batch": batches,
    }


def _fmt_episode(name: str, r: dict[str, Any]) -> str:
    fail = (
        "none"
        if r["first_failure_cause"] == "none"
        else f"swing {r['swings_before_first_failure'] + 1} ({r['first_failure_cause']})"
    )
    return (
        f"| {name} | {r['swings_ok']}/{r['swings']} | {r['swings_before_first_failure']} | {fail}"
        f" | {r['faults']} | {r['simulated_s']:.1f} | {r['wall_s']:.0f} | {r['compile_s']:.0f}"
        f" | {r['steps_per_s']:,.0f} | {r['slip_first_mm']:.2f} / {r['slip_last_mm']:.2f}"
        f" | {r['slip_roll_first_deg']:.2f} / {r['slip_roll_last_deg']:.2f} |"
    )


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench soak", description=__doc__)
    ap.add_argument("--swings", type=int, default=200, help="swings in the long episode")
    ap.add_argument("--controller", default="pd_nominal", help="pd_nominal, gail or gail@DIR")
    ap.add_argument("--batch", type=int, default=1, help="MJX episodes run side by side")
    ap.add_argument("--chunk-steps", type=int, default=1000, help="physics steps per MJX call")
    ap.add_argument("--batches", type=int, default=20, help="eval batches of the memory part")
    ap.add_argument("--mem-episodes", type=int, default=8, help="episodes per memory batch")
    ap.add_argument("--max-growth", type=float, default=MAX_GROWTH_MIB, help="MiB per batch")
    ap.add_argument("--parts", default="bars,episode,memory", help="comma list of the parts")
    ap.add_argument("--out", default=None, help="write the numbers as JSON to this file")
    args = ap.parse_args(argv)
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    if parts - {"bars", "episode", "memory"} or not parts:
        ap.error(f"--parts: choose from bars, episode, memory, got {args.parts!r}")
    if args.controller not in ("pd_nominal", "gail") and not args.controller.startswith("gail@"):
        ap.error(f"--controller must be pd_nominal, gail or gail@DIR, got {args.controller!r}")
    if min(args.swings, args.batch, args.chunk_steps, args.batches, args.mem_episodes) < 1:
        ap.error("--swings, --batch, --chunk-steps, --batches and --mem-episodes must be >= 1")
    out: dict[str, Any] = {"args": vars(args), "jax": jax.__version__, "mujoco": mujoco.__version__}
    print(
        f"soak: {args.controller}, jax {jax.__version__}, mujoco {mujoco.__version__},"
        f" {jax.devices()[0].platform}, load average {' '.join(f'{x:.2f}' for x in _load())}"
    )
    failed = False
    if parts & {"bars", "episode"}:
        runner = Runner(eval_config(args.swings, args.batch, args.controller))
        bars = int(runner.setup.base.bar_count)
        prog = mjx_program(runner, runner.setup, args.controller, args.batch, args.chunk_steps)
        print(
            f"long episode program: {bars} bars, MJX batch {args.batch}, {args.chunk_steps} steps"
            f" per call, compile {prog.compile_s:.0f} s"
        )
    if "bars" in parts:
        out["bars"] = bar_cost(runner, prog, args.controller, args.batch, args.chunk_steps)
        print("| bars | MJX episode steps/s | MJX compile [s] | MuJoCo C bare steps/s |")
        print("|---|---|---|---|")
        for r in out["bars"]:
            print(
                f"| {r['bars']} | {r['mjx_steps_per_s']:,.0f} | {r['mjx_compile_s']:.0f}"
                f" | {r['c_bare_steps_per_s']:,.0f} |"
            )
        a, b = out["bars"]
        print(
            f"{b['bars']} vs 6 bars: MJX x{b['mjx_steps_per_s'] / a['mjx_steps_per_s']:.2f},"
            f" MuJoCo C x{b['c_bare_steps_per_s'] / a['c_bare_steps_per_s']:.2f}",
            flush=True,
        )
    if "episode" in parts:
        res_mjx = run_episode(prog, args.swings, "MJX")
        del prog
        res_c = run_episode(c_program(runner, args.controller, args.chunk_steps), args.swings, "C")
        out["episode"] = {"mjx": res_mjx, "c": res_c}
        print(f"long episode: {args.swings} swings, nominal robot, {args.controller}")
        print(
            "| simulator | swings ok | before 1st failure | 1st failure | faults | simulated [s]"
            f" | wall [s] | compile [s] | steps/s | slip first/last {TREND} [mm]"
            f" | roll first/last {TREND} [deg] |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        print(_fmt_episode(f"MJX (batch {args.batch})", res_mjx))
        print(_fmt_episode("MuJoCo C", res_c))
        if args.batch > 1:
            print(f"MJX episodes agree: {res_mjx['episodes_agree']}")
        print(
            f"MJX / C steps/s: {res_mjx['steps_per_s'] / res_c['steps_per_s']:.2f};"
            f" failure causes MJX {_nonzero(res_mjx['causes'])}, C {_nonzero(res_c['causes'])}",
            flush=True,
        )
    if "memory" in parts:
        mem = memory(args.controller, args.batches, args.mem_episodes)
        mem["max_growth_mib_per_batch"] = args.max_growth
        failed = mem["growth_mib_per_batch"] > args.max_growth
        mem["passed"] = not failed
        out["memory"] = mem
        rss = " ".join(f"{r['rss_mib']:.0f}" for r in mem["rows"])
        print(
            f"memory: {args.batches} eval batches of {args.mem_episodes} episodes x 1 swing"
            f" ({args.controller}, scale 1); RSS before {mem['rss_before_mib']:.0f} MiB, after"
            f" each batch [MiB]: {rss}"
        )
        print(
            f"RSS growth batch {mem['from_batch']} -> {mem['to_batch']}:"
            f" {mem['growth_mib']:+.1f} MiB, {mem['growth_mib_per_batch']:+.2f} MiB/batch"
            f" (fit {mem['fit_slope_mib_per_batch']:+.2f}); limit {args.max_growth:g} MiB/batch:"
            f" {'FAIL' if failed else 'ok'}; s/batch after the first:"
            f" {np.median([r['wall_s'] for r in mem['rows'][1:]] or [np.nan]):.1f}"
        )
    if args.out:
        print(f"wrote {write_json_atomic(args.out, out)}")
    return 1 if failed else 0


def _load() -> tuple[float, ...]:
    try:
        return os.getloadavg()
    except OSError:
        return (float("nan"),) * 3


def _nonzero(causes: dict[str, int]) -> dict[str, int]:
    return {k: v for k, v in causes.items() if v} or {"none": 0}
