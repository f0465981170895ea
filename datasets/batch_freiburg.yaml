# hslam batch manifest: the three Freiburg benchmark bags (Kuemmerle et al. 2009) with their
# relations, x two configs. Paths are relative to this file (the shared datasets folder beside
# the checkout; see ../README.md for where to download the bags).
#   hslam batch datasets/batch_freiburg.yaml -o out/batch_freiburg --workers 2
logs:
  - {path: ../../shared/datasets/freiburg/intel.bag, relations: ../../shared/datasets/freiburg/intel.relations}
  - {path: ../../shared/datasets/freiburg/fr079.bag, relations: ../../shared/datasets/freiburg/fr079.relations}
  - {path: ../../shared/datasets/freiburg/mit-csail.bag, relations: ../../shared/datasets/freiburg/mit-csail.relations}
configs:
  - name: default             # the built-in defaults
  - name: max-path-20         # longer submaps: a new one after 20 m of path (default 15 m)
    overrides: {submaps: {max_path: 20.0}}
retries: 1
