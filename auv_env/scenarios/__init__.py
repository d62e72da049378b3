"""Built-in scenario files (TOML, the schema of design section 11); list them with ``auv-env scenarios``."""
