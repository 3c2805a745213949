"""Configuration files: where the shared ones are, and how every one is read and checked.

- `share`: the package's shared files (battery presets, missions, the sample bag);
- `yaml_files`: the one YAML reader (bounded size, depth and aliases; one-line errors);
- `schema`: the checks of parsed files (missing, unknown with "did you mean", types, ranges).
"""
