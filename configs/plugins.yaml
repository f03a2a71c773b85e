# Out-of-tree plug-ins by alias: kind -> {name: "module:attr" or "path/to/file.py:attr"}.
# A relative file path is read from the folder of this file. Point the ASSCG_PLUGINS environment variable at
# your own file to register yours (it replaces this one).
benchmarks:
  synthetic: ../examples/synthetic/benchmark.py:SyntheticSuite
adapters:
  synthetic: ../examples/synthetic/benchmark.py:SyntheticAdapterEntry
