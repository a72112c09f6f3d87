"""``navfuse world …``: preview sheet, satellite gallery, training pairs.

Heavy imports (torch, cv2, numba) happen inside the commands.
"""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(help="The tiled map world: preview sheet, satellite gallery, CVGL training pairs.", no_args_is_help=True)

_SOURCE_HELP = "tile source: procedural | osm | geotiff | xyz | mbtiles"


def _source(source: str, path: Path | None, dsm: Path | None, zoom: int | None, seed: int, lat: float, lon: float, h: float):
    from navfuse.records import GeoOrigin
    from sim.world.sources import make_source

    return make_source(source, GeoOrigin(lat, lon, h), path, dsm, zoom, seed)


@app.command()
def preview(
    out: Path = typer.Option(Path("docs/images/world_preview.png"), help="PNG sheet to write"),
    source: str = typer.Option("procedural", help=_SOURCE_HELP),
    path: Path | None = typer.Option(None, help="data file/folder of the source (osm: .osm.pbf; default: bundled Helsinki)"),
    dsm: Path | None = typer.Option(None, help="GeoTIFF DSM for --source geotiff"),
    zoom: int | None = typer.Option(None, help="zoom level for xyz / mbtiles"),
    seed: int = typer.Option(0, help="procedural city seed"),
    lat: float = typer.Option(60.1699, help="origin latitude, deg"),
    lon: float = typer.Option(24.9384, help="origin longitude, deg"),
    h: float = typer.Option(0.0, help="origin (ground) height, m"),
    north: float = typer.Option(0.0, help="target point north of the origin, m"),
    east: float = typer.Option(0.0, help="target point east of the origin, m"),
    dpi: int = typer.Option(110, help="PNG resolution"),
) -> None:
    """Write a PNG sheet: drone views (RGB, depth, normals, orthorectified) beside satellite tiles."""
    import torch

    from sim.world.preview import preview_figure, preview_panels

    torch.set_num_threads(1)  # shading; the march uses numba threads
    src = _source(source, path, dsm, zoom, seed, lat, lon, h)
    rows = preview_panels(src, (north, east))
    fig = preview_figure(rows, title=f"{src.describe()} — target N{north:.0f} E{east:.0f} m of ({lat:.4f}, {lon:.4f})")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    typer.echo(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB)")


@app.command()
def gallery(
    out: Path = typer.Option(..., help="cache folder for the tiles and index.json"),
    source: str = typer.Option("procedural", help=_SOURCE_HELP),
    path: Path | None = typer.Option(None, help="data file/folder of the source"),
    dsm: Path | None = typer.Option(None, help="GeoTIFF DSM for --source geotiff"),
    zoom: int | None = typer.Option(None, help="zoom level for xyz / mbtiles"),
    seed: int = typer.Option(0, help="procedural city seed"),
    lat: float = typer.Option(60.1699, help="origin latitude, deg"),
    lon: float = typer.Option(24.9384, help="origin longitude, deg"),
    h: float = typer.Option(0.0, help="origin (ground) height, m"),
    north_min: float = typer.Option(-500.0, help="area south edge, m north of the origin"),
    north_max: float = typer.Option(500.0, help="area north edge, m"),
    east_min: float = typer.Option(-500.0, help="area west edge, m east of the origin"),
    east_max: float = typer.Option(500.0, help="area east edge, m"),
    tile_size: float = typer.Option(200.0, help="tile side, m"),
    overlap: float = typer.Option(0.5, help="overlap of neighbouring tiles, fraction"),
    image_px: int = typer.Option(256, help="tile image side, px (GSD = tile size / px)"),
) -> None:
    """Cut an area into north-up satellite tiles with georeference (reused when unchanged)."""
    from tqdm import tqdm

    from sim.world.gallery import GalleryConfig, write_gallery

    src = _source(source, path, dsm, zoom, seed, lat, lon, h)
    cfg = GalleryConfig(north_min_m=north_min, north_max_m=north_max, east_min_m=east_min, east_max_m=east_max,
                        tile_size_m=tile_size, overlap=overlap, image_px=image_px)
    bar = tqdm(desc="gallery tiles", unit="tile")

    def progress(done, total):
        bar.total = total
        bar.update(done - bar.n)

    index = write_gallery(src, cfg, out, progress)
    bar.close()
    state = "reused" if index["reused"] else "wrote"
    typer.echo(f"{state} {len(index['tiles'])} tiles at {cfg.gsd_m:.3f} m/px in {out}")


@app.command()
def pairs(
    out: Path = typer.Option(..., help="dataset root (University-1652 layout)"),
    source: str = typer.Option("procedural", help=_SOURCE_HELP),
    path: Path | None = typer.Option(None, help="data file/folder of the source"),
    seed: int = typer.Option(0, help="world and sampling seed"),
    lat: float = typer.Option(60.1699, help="origin latitude, deg"),
    lon: float = typer.Option(24.9384, help="origin longitude, deg"),
    train_classes: int = typer.Option(24),
    val_classes: int = typer.Option(6),
    test_classes: int = typer.Option(8),
    test_distractors: int = typer.Option(4, help="gallery-only test tiles without drone queries"),
    frames_per_class: int = typer.Option(4),
    image_px: int = typer.Option(256),
    effects: bool = typer.Option(False, help="camera effects on drone frames: motion blur, noise, vignetting, JPEG"),
) -> None:
    """Render drone/satellite training pairs from disjoint train/val/test regions."""
    import torch
    from tqdm import tqdm

    from sim.camera.effects import ExposureConfig
    from sim.world.pairs import PairConfig, write_pairs

    torch.set_num_threads(1)  # shading; the march uses numba threads
    src = _source(source, path, None, None, seed, lat, lon, 0.0)
    cfg = PairConfig(seed=seed, train_classes=train_classes, val_classes=val_classes, test_classes=test_classes,
                     test_distractors=test_distractors, frames_per_class=frames_per_class, image_px=image_px, tile_px=image_px,
                     exposure=ExposureConfig() if effects else None)
    bar = tqdm(desc="classes", unit="class")

    def progress(done, total):
        bar.total = total
        bar.update(done - bar.n)

    manifest = write_pairs(src, cfg, out, progress)
    bar.close()
    typer.echo(f"wrote {len(manifest['classes'])} classes to {out} (seed {seed})")
