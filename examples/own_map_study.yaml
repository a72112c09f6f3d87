# navfuse run over your own map (docs/own_map.md): an F450 loop over the example map of
# `python -m sim.world.example_map data/my_map`, GNSS lost at 20 s, CVGL fixes from the model
# trained on that map (`navfuse cvgl train ... --out runs/my_map`). Paths are relative to this file.
#   navfuse run examples/own_map_study.yaml --out runs/my_map_run
# A GeoTIFF, XYZ or MBTiles map anchors the flight: the route's north/east metres are read from
# the map's centre (world.lat/lon to choose the point), and a route off the map is an error.
scenario:
  name: my-map-f450-loop
  duration_s: 150.0
  seed: 1
  origin: {lat_deg: 0.0, lon_deg: 0.0}   # replaced by the map's centre
  airframe: F450
  route:
    start_ne_m: [0.0, 0.0]
    # a 370 × 470 m rectangle; its north-east corner lies in the map's no-data quarter
    waypoints_ne_m: [[-120.0, 250.0], [350.0, 250.0], [350.0, -120.0], [-120.0, -120.0]]
    altitude_agl_m: 150.0
    speed_mps: 12.0
    loop: true
world: {source: geotiff, path: ../data/my_map/ortho.tif, dsm: ../data/my_map/dsm.tif}
# world: {source: xyz, path: ../data/my_map/xyz}            # the same imagery as XYZ tiles
# world: {source: mbtiles, path: ../data/my_map/map.mbtiles} # or as MBTiles
gnss_denied: [[20.0, null]]
fix_source:
  kind: cvgl
  cvgl: {model: ../runs/my_map/last.pt}   # or shipped (200 m tiles, trained on the procedural city)
