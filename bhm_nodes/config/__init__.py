"""The package's shared files (battery files, presets, the sample bag) and reading config files."""
