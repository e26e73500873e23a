"""Scene jobs: ``mpahrl check-scene``, ``mpahrl show-scene``, ``mpahrl build-tasks``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mpahrl import atomic_io
from mpahrl.errors import ConfigurationError


def open_apartment_env(layout: int, render: bool = False, scene: str = "embedded", build_config: str | None = None):
    """A cpu ``mpahrl/ApartmentScene-v0`` env, reset."""
    import sims.envs  # noqa: F401  (registers the envs)
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    kwargs = dict(layout=layout, scene=scene, build_config=build_config, obs_mode="state", sim_backend="cpu")
    if render:
        kwargs["render_mode"] = "rgb_array"
    else:
        kwargs["render_backend"] = "none"
    env = make_maniskill_env("mpahrl/ApartmentScene-v0", **kwargs)
    env.reset(seed=0)
    return env


def layouts_from_args(layout: int | None, all_layouts: bool) -> list[int]:
    from sims.scenes.layout import N_LAYOUTS

    if all_layouts:
        return list(range(N_LAYOUTS))
    if layout is None:
        raise ConfigurationError("give --layout N or --all")
    if not 0 <= layout < N_LAYOUTS:
        raise ConfigurationError(f"unknown layout {layout}: the embedded apartments are 0..{N_LAYOUTS - 1}")
    return [layout]


def run_check_scene(layouts: list[int], n: int, seed: int, progress: bool = True) -> dict:
    from tqdm import tqdm

    from mpahrl.consistency.scene import SceneCheckConfig, check_scene, summarize
    from sims.scenes.layout import APARTMENT_SIZE

    reports = []
    for idx in tqdm(layouts, desc="check-scene", unit="layout", disable=not progress):
        t0 = time.perf_counter()
        env = open_apartment_env(idx)
        build_s = time.perf_counter() - t0
        try:
            r = check_scene(
                env, f"layout{idx:02d}", (0.0, 0.0, *APARTMENT_SIZE), SceneCheckConfig(n=n, seed=seed + idx)
            )
            r.seconds["env_build"] = build_s
            reports.append(r)
        finally:
            env.close()
    return summarize(reports)


def format_scene_summary(s: dict) -> str:
    lines = ["Scene consistency: Drake twin vs SAPIEN (robot touches the scene?)"]
    for r in s["per_layout"]:
        lines.append(
            f"  {r['scene']}  {r['n_configs']} configs ({r['n_outside_band']} outside the 1 cm band)  "
            f"colliding SAPIEN {r['n_colliding_sapien']} / Drake {r['n_colliding_drake']}  "
            f"agreement {r['agreement']:.4f}, outside band {r['agreement_outside_band']:.4f}"
        )
    for d in s["disagreements"][:20]:
        lines.append(
            f"    - {d['scene']} config {d['config_index']}: SAPIEN {d['sapien_pairs']} Drake {d['drake_pairs']} "
            f"(closest {d['closest_distance'] * 1000:.1f} mm{', in band' if d['in_band'] else ''})"
        )
    lines.append(
        f"agreement outside band {s['agreement']:.4f} (goal >= {s['goal']}): {'PASS' if s['passed'] else 'FAIL'}"
    )
    return "\n".join(lines)


def run_show_scene(layout: int, out: Path, camera: bool) -> list[Path]:
    from sims.scenes.layout import make_layout
    from sims.scenes.map_plot import save_layout_map

    written = [save_layout_map(make_layout(layout), out)]
    if camera:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np

        env = open_apartment_env(layout, render=True)
        try:
            img = env.render()
            frame = np.asarray(img[0] if getattr(img, "ndim", 0) == 4 else img)
        finally:
            env.close()
        cam = out.with_name(out.stem + "_camera" + out.suffix)
        with atomic_io.atomic_path(cam) as tmp:
            plt.imsave(tmp, frame, format="png")
        written.append(cam)
    return written


def run_build_tasks(check: bool) -> int:
    from sims.scenes.task_gen import TASK_DIR, all_generated, write_task_files

    stale = write_task_files(check)
    if check and stale:
        print(f"out of date: {', '.join(stale)}; run `mpahrl build-tasks`", file=sys.stderr)
        return 1
    verb = "checked" if check else f"wrote {len(stale)} changed of"
    print(f"[tasks] {verb} {len(all_generated())} task files in {TASK_DIR}")
    return 0
