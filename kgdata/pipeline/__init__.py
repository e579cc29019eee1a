"""The top of the house: TOML recipes (``recipe``) and running a recipe's stages in order,
resumably (``run``)."""
