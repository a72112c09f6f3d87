"""``navfuse world …``: preview sheet, satellite gallery, training pairs.

Every command takes the same map options, defined once below (:data:`SourceOpt` …):
``--source --path --dsm --zoom --lat --lon --h --seed``. Left out, ``--lat/--lon`` put
the origin at the map's centre (see :func:`sim.world.sources.make_source`). Paths and
options are checked (file system only) before anything heavy is imported; heavy imports
(torch, cv2, numba, rasterio) happen inside the commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

app = typer.Typer(help="The tiled map world: preview sheet, satellite gallery, CVGL training pairs.", no_args_is_help=True)

# --- the map options, one definition for every world command ------------------------------
SourceOpt = Annotated[str, typer.Option("--source", help="tile source: procedural | osm | geotiff | xyz | mbtiles")]
PathOpt = Annotated[Optional[Path], typer.Option("--path", help="the map: GeoTIFF file, XYZ folder (z/x/y.png), MBTiles file, or .osm.pbf (osm; default: bundled Helsinki)")]
DsmOpt = Annotated[Optional[Path], typer.Option("--dsm", help="GeoTIFF DSM (m) for --source geotiff")]
ZoomOpt = Annotated[Optional[int], typer.Option("--zoom", help="zoom level for xyz / mbtiles (default: the highest held)")]
SeedOpt = Annotated[int, typer.Option("--seed", help="world (procedural city) and sampling seed")]
LatOpt = Annotated[Optional[float], typer.Option("--lat", help="origin latitude, deg (default: the map's centre; Helsinki for procedural/osm)")]
LonOpt = Annotated[Optional[float], typer.Option("--lon", help="origin longitude, deg (default: the map's centre)")]
HOpt = Annotated[Optional[float], typer.Option("--h", help="origin (ground) height, m (default: the DSM there, else 0)")]
TileSizeOpt = Annotated[Optional[float], typer.Option("--tile-size", help="satellite tile side, m (default: per command, scaled to the map)")]
ImagePxOpt = Annotated[int, typer.Option("--image-px", help="image side, px")]
NorthMinOpt = Annotated[Optional[float], typer.Option("--north-min", help="area south edge, m north of the origin (default: the map's covered box)")]
NorthMaxOpt = Annotated[Optional[float], typer.Option("--north-max", help="area north edge, m")]
EastMinOpt = Annotated[Optional[float], typer.Option("--east-min", help="area west edge, m east of the origin")]
EastMaxOpt = Annotated[Optional[float], typer.Option("--east-max", help="area east edge, m")]


def open_map(source: str, path: Path | None, dsm: Path | None, zoom: int | None, seed: int, lat: float | None,
             lon: float | None, h: float | None):
    """Check the map options (file system only), then build the tile source."""
    from sim.world.sources import check_source_args

    check_source_args(source, path, dsm, zoom)
    from sim.world.sources import make_source

    return make_source(source, None, path, dsm, zoom, seed, lat=lat, lon=lon, h=h)


def _check_out(out: Path, what: str) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file, expected a folder for the {what}")


def _area(src, north_min, north_max, east_min, east_max):
    from sim.world.gallery import default_area

    box = default_area(src)
    given = (north_min, north_max, east_min, east_max)
    return tuple(b if g is None else g for g, b in zip(given, box))


def _parse_views(text: str | None):
    from sim.world.preview import DEFAULT_VIEWS

    if not text:
        return DEFAULT_VIEWS
    views = []
    for item in text.split(","):
        parts = item.split(":")
        try:
            alt, pitch, heading = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"view {item!r} is not ALT:PITCH:HEADING (m, deg, deg)") from None
        views.append((alt, pitch, heading))
    return tuple(views)


def _map_line(src) -> str:
    o = src.origin
    ext = src.extent_ne()
    where = "" if ext is None else f", extent N[{ext[0]:.0f}, {ext[1]:.0f}] E[{ext[2]:.0f}, {ext[3]:.0f}] m"
    return f"map {src.describe()}: origin {o.lat_deg:.6f}, {o.lon_deg:.6f}, h {o.h_m:.1f} m{where}"


@app.command()
def preview(
    out: Annotated[Path, typer.Option(help="PNG sheet to write")] = Path("docs/images/world_preview.png"),
    source: SourceOpt = "procedural",
    path: PathOpt = None,
    dsm: DsmOpt = None,
    zoom: ZoomOpt = None,
    seed: SeedOpt = 0,
    lat: LatOpt = None,
    lon: LonOpt = None,
    h: HOpt = None,
    north: Annotated[float, typer.Option(help="target point north of the origin, m")] = 0.0,
    east: Annotated[float, typer.Option(help="target point east of the origin, m")] = 0.0,
    tile_size: TileSizeOpt = None,
    image_px: ImagePxOpt = 256,
    views: Annotated[Optional[str], typer.Option(help="views ALT:PITCH:HEADING,… (m, deg from nadir, deg); default 150:0:20,220:25:110,300:45:250")] = None,
    fit: Annotated[bool, typer.Option(help="fit the views and the tile to the map's coverage")] = True,
    dpi: Annotated[int, typer.Option(help="PNG resolution")] = 110,
) -> None:
    """Write a PNG sheet: drone views (RGB, depth, normals, orthorectified) beside satellite tiles."""
    chosen = _parse_views(views)
    if out.suffix.lower() != ".png":
        raise ValueError(f"{out} should end in .png")
    src = open_map(source, path, dsm, zoom, seed, lat, lon, h)
    import torch

    from sim.world.preview import preview_figure, preview_panels

    torch.set_num_threads(1)  # shading; the march uses numba threads
    rows = preview_panels(src, (north, east), chosen, image_px=image_px, tile_size_m=tile_size or 250.0, fit=fit)
    o = src.origin
    fig = preview_figure(rows, title=f"{src.describe()} — target N{north:.0f} E{east:.0f} m of ({o.lat_deg:.4f}, {o.lon_deg:.4f})")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    typer.echo(_map_line(src))
    for r in rows:
        typer.echo(f"view {r['alt']:.0f} m, pitch {r['pitch']:.0f}°, heading {r['heading']:.0f}°: {100 * r['nodata']:.1f} % no-data")
    typer.echo(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB)")


@app.command()
def gallery(
    out: Annotated[Path, typer.Option(help="cache folder for the tiles and index.json")],
    source: SourceOpt = "procedural",
    path: PathOpt = None,
    dsm: DsmOpt = None,
    zoom: ZoomOpt = None,
    seed: SeedOpt = 0,
    lat: LatOpt = None,
    lon: LonOpt = None,
    h: HOpt = None,
    north_min: NorthMinOpt = None,
    north_max: NorthMaxOpt = None,
    east_min: EastMinOpt = None,
    east_max: EastMaxOpt = None,
    tile_size: TileSizeOpt = None,
    overlap: Annotated[float, typer.Option(help="overlap of neighbouring tiles, fraction")] = 0.5,
    image_px: ImagePxOpt = 256,
    min_coverage: Annotated[float, typer.Option(help="write a tile only when this share of it is map ground")] = 0.95,
) -> None:
    """Cut an area into north-up satellite tiles with georeference (reused when unchanged,
    resumed when interrupted; tiles under --min-coverage are listed as skipped)."""
    _check_out(out, "gallery")
    src = open_map(source, path, dsm, zoom, seed, lat, lon, h)
    from tqdm import tqdm

    from sim.world.gallery import GalleryConfig, write_gallery

    n0, n1, e0, e1 = _area(src, north_min, north_max, east_min, east_max)
    cfg = GalleryConfig(north_min_m=n0, north_max_m=n1, east_min_m=e0, east_max_m=e1, tile_size_m=tile_size or 200.0,
                        overlap=overlap, image_px=image_px, min_coverage=min_coverage)
    bar = tqdm(desc="gallery tiles", unit="tile")

    def progress(done, total):
        bar.total = total
        bar.update(done - bar.n)

    try:
        index = write_gallery(src, cfg, out, progress)
    finally:
        bar.close()
    typer.echo(_map_line(src))
    state = "reused" if index["reused"] else "wrote"
    resumed = f" ({index['resumed']} kept from an interrupted run)" if index.get("resumed") else ""
    typer.echo(f"{state} {len(index['tiles'])} tiles at {cfg.gsd_m:.3f} m/px in {out}{resumed}; "
               f"skipped {len(index.get('skipped', []))} covered < {100 * min_coverage:.0f} %")


@app.command()
def pairs(
    out: Annotated[Path, typer.Option(help="dataset root (University-1652 layout)")],
    source: SourceOpt = "procedural",
    path: PathOpt = None,
    dsm: DsmOpt = None,
    zoom: ZoomOpt = None,
    seed: SeedOpt = 0,
    lat: LatOpt = None,
    lon: LonOpt = None,
    h: HOpt = None,
    tile_size: TileSizeOpt = None,
    region_min: Annotated[Optional[float], typer.Option(help="nearest class centre to the origin, m (default: scaled to the map)")] = None,
    region_max: Annotated[Optional[float], typer.Option(help="farthest class centre, m (default: scaled to the map)")] = None,
    train_classes: Annotated[Optional[int], typer.Option(help="default 24, or scaled to the map")] = None,
    val_classes: Annotated[Optional[int], typer.Option(help="default 6, or scaled to the map")] = None,
    test_classes: Annotated[Optional[int], typer.Option(help="default 8, or scaled to the map")] = None,
    test_distractors: Annotated[Optional[int], typer.Option(help="gallery-only test tiles without drone queries")] = None,
    frames_per_class: Annotated[int, typer.Option()] = 4,
    image_px: ImagePxOpt = 256,
    max_nodata: Annotated[float, typer.Option(help="largest share of a tile or frame that may be off the map")] = 0.05,
    effects: Annotated[bool, typer.Option(help="camera effects on drone frames: motion blur, noise, vignetting, JPEG")] = False,
    sample_seed: Annotated[Optional[int], typer.Option(help="sampling seed of places and poses (default: --seed)")] = None,
    tile_px: Annotated[Optional[int], typer.Option(help="satellite tile (and rectified query) side, px (default: --image-px)")] = None,
    layout_kind: Annotated[str, typer.Option("--layout", help="sectors (random tiles in bearing sectors) | grid (regular grid, unbounded)")] = "sectors",
    spacing: Annotated[Optional[float], typer.Option(help="grid layout: tile-centre spacing, m (default: half a tile)")] = None,
    grid_origin_north: Annotated[float, typer.Option(help="grid layout: centre of the first block, m north of the origin")] = 0.0,
    grid_origin_east: Annotated[float, typer.Option(help="grid layout: centre of the first block, m east of the origin")] = 0.0,
    split_gap: Annotated[float, typer.Option(help="grid layout: gap between the split blocks, m")] = 1200.0,
    grid_rows: Annotated[Optional[int], typer.Option(help="grid layout: rows of each split's block (default: nearly square)")] = None,
    altitude_min: Annotated[Optional[float], typer.Option(help="drone AGL range, m (default 150, or scaled to the map)")] = None,
    altitude_max: Annotated[Optional[float], typer.Option(help="default 300, or scaled to the map")] = None,
    altitude_levels: Annotated[Optional[str], typer.Option(help="comma-separated AGLs, m, cycled per frame (instead of the range)")] = None,
    pitch_max: Annotated[float, typer.Option(help="largest camera pitch from nadir, deg")] = 45.0,
    query: Annotated[str, typer.Option(help="raw (oblique frames) | rectified (north-up ground views, perturbed pose)")] = "raw",
    raw_copy: Annotated[bool, typer.Option(help="with --query rectified: also write val/test raw frames to val_raw/test_raw")] = False,
    workers: Annotated[int, typer.Option(help="rendering processes")] = 1,
) -> None:
    """Render drone/satellite training pairs from disjoint train/val/test regions.

    Resumes: rerunning the same command skips the places already written."""
    _check_out(out, "pair dataset")
    src = open_map(source, path, dsm, zoom, seed, lat, lon, h)
    import torch
    from tqdm import tqdm

    from sim.camera.effects import ExposureConfig
    from sim.world.coverage import pair_layout
    from sim.world.pairs import PairConfig, PlacementError, write_pairs

    torch.set_num_threads(1)  # shading; the march uses numba threads
    layout = pair_layout(src)
    given = dict(tile_size_m=tile_size, train_classes=train_classes, val_classes=val_classes, test_classes=test_classes,
                 test_distractors=test_distractors)
    layout.update({k: v for k, v in given.items() if v is not None})
    if region_min is not None or region_max is not None:
        lo, hi = layout.get("region_radius_m", PairConfig().region_radius_m)
        layout["region_radius_m"] = (lo if region_min is None else region_min, hi if region_max is None else region_max)
    if layout_kind == "grid":
        layout.pop("region_radius_m", None)
    levels = tuple(float(a) for a in altitude_levels.split(",")) if altitude_levels else None
    alt_lo, alt_hi = layout.pop("altitude_m", (150.0, 300.0))
    altitude = (alt_lo if altitude_min is None else altitude_min, alt_hi if altitude_max is None else altitude_max)
    try:
        cfg = PairConfig(seed=seed if sample_seed is None else sample_seed, frames_per_class=frames_per_class, image_px=image_px,
                         tile_px=tile_px or image_px, max_nodata=max_nodata, exposure=ExposureConfig() if effects else None,
                         layout=layout_kind, grid_spacing_m=spacing, grid_origin_ne_m=(grid_origin_north, grid_origin_east),
                         split_gap_m=split_gap, grid_rows=grid_rows, altitude_m=altitude, altitude_levels_m=levels,
                         pitch_deg=(0.0, pitch_max), query=query, raw_copy=raw_copy, **layout)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    bar = tqdm(desc="classes", unit="class")
    import time

    t0 = time.perf_counter()

    def progress(done, total):
        bar.total = total
        bar.update(done - bar.n)

    auto = [k for k in ("train_classes", "val_classes", "test_classes", "test_distractors") if given.get(k) is None and k in layout]
    try:
        while True:
            try:
                manifest = write_pairs(src, cfg, out, progress, workers=workers)
                break
            except PlacementError:
                # counts scaled to the map (not given): the regions hold fewer, try 3/4 of them
                smaller = {k: max(1 if k != "test_distractors" else 0, int(getattr(cfg, k) * 0.75)) for k in auto}
                if not auto or all(smaller[k] == getattr(cfg, k) for k in auto):
                    raise
                cfg = cfg.model_copy(update=smaller)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    typer.echo(f"{elapsed:.0f} s, {manifest.get('rendered_frames', 0) / max(elapsed, 1e-9):.1f} drone frames/s "
               f"({manifest.get('rendered_frames', 0)} frames rendered in this call, {workers} worker(s))")
    typer.echo(_map_line(src))
    counts = {s: sum(c["split"] == s for c in manifest["classes"]) for s in ("train", "val", "test")}
    typer.echo(f"wrote {len(manifest['classes'])} classes ({counts['train']} train, {counts['val']} val, {counts['test']} test) "
               f"of {cfg.tile_size_m:.0f} m tiles to {out} (seed {seed}; {manifest.get('views_redrawn', 0)} views redrawn to stay on the map)")
