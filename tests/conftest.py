import jax

# Tests run in float64 (DESIGN section 4); the library itself never touches jax.config.
jax.config.update("jax_enable_x64", True)
