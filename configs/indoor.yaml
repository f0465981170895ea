# Indoor office / lab logs (Freiburg, Intel, MIT): 0.05 m cells, 40 m submaps.
# Only the keys that differ from configs/default.yaml are listed.
grid:
  resolution: 0.05
submaps:
  policy: boundary
  width: 40.0
  height: 40.0
  margin: 12.0
preprocess:
  free_cap: 10.0
