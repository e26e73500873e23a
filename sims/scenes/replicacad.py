"""The ReplicaCAD path: the same environments on MS-HAB's ReplicaCAD apartments.

ReplicaCAD (scenes) and ReplicaCADRearrange (HAB episodes, task plans) come from a hub that
must be downloaded once with ManiSkill's own tool. When they are present, scenes are built by
mani-skill's ``ReplicaCADSceneBuilder`` (so ManiSkill decides poses, collision meshes and
collision bits) and mirrored into Drake by the same ``DrakeSceneTwin`` as the embedded
apartments; when they are absent, :func:`require_replicacad` says what is missing and how to
get it.
"""

from __future__ import annotations

from pathlib import Path

from mpahrl.errors import MpahrlError

DOWNLOAD_COMMANDS = (
    "python -m mani_skill.utils.download_asset ReplicaCAD",
    "python -m mani_skill.utils.download_asset ReplicaCADRearrange",
)


class AssetMissingError(MpahrlError):
    """Assets that must be downloaded are not on this machine."""


def asset_dir() -> Path:
    from mani_skill import ASSET_DIR

    return Path(ASSET_DIR)


def required_paths(root: Path | None = None) -> dict[str, Path]:
    root = Path(root) if root is not None else asset_dir()
    base = root / "scene_datasets" / "replica_cad_dataset"
    return {
        "ReplicaCAD scene configs": base / "configs" / "scenes",
        "ReplicaCAD stages": base / "stages",
        "ReplicaCADRearrange episodes": base / "rearrange",
    }


def missing_replicacad_assets(root: Path | None = None) -> dict[str, Path]:
    return {k: p for k, p in required_paths(root).items() if not p.is_dir()}


def require_replicacad(root: Path | None = None) -> None:
    """Raise :class:`AssetMissingError` naming every missing folder and the download commands."""
    missing = missing_replicacad_assets(root)
    if missing:
        where = "\n".join(f"  - {k}: {p}" for k, p in missing.items())
        cmds = "\n".join(f"  {c}" for c in DOWNLOAD_COMMANDS)
        raise AssetMissingError(
            f"ReplicaCAD assets are missing:\n{where}\nDownload them with ManiSkill's tool (into $MS_ASSET_DIR, "
            f"default ~/.maniskill/data; needs network access to the asset hub):\n{cmds}\n"
            "The embedded apartments (scene='embedded') need no download."
        )


def replicacad_scene_builder(env, build_configs: list[str] | None = None):
    """mani-skill's ReplicaCAD scene builder for ``env``, after checking the assets."""
    require_replicacad()
    from mani_skill.utils.scene_builder.replicacad.scene_builder import ReplicaCADSceneBuilder

    builder = ReplicaCADSceneBuilder(env, include_staging_scenes=True)
    if build_configs:
        unknown = [b for b in build_configs if b not in builder.build_configs]
        if unknown:
            raise AssetMissingError(f"ReplicaCAD build configs {unknown} are not in the downloaded dataset")
    return builder
