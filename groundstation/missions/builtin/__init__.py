"""The built-in missions (TOML): the paper's Section V experiments, exactly as printed."""
