# Out-of-tree plug-ins by alias: kind -> {name: "module:attr" or "path/to/file.py:attr"}.
# Point the ASSCG_PLUGINS environment variable at your own file to register yours.
benchmarks:
  synthetic: examples/synthetic/benchmark.py:SyntheticSuite
