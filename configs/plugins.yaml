# Out-of-tree plug-ins by alias: kind -> {name: "module:attr" or "path/to/file.py:attr"}.
# A relative file path is read from the folder of this file. Name your own plug-ins files in the ASSCG_PLUGINS
# environment variable (separated by ":"); their aliases are added to these.
benchmarks:
  synthetic: ../examples/synthetic/benchmark.py:SyntheticSuite
adapters:
  synthetic: ../examples/synthetic/benchmark.py:SyntheticAdapterEntry
