"""Built-in scenario files (TOML, the schema of SPEC section 11); list them with ``auv-env scenarios``."""
