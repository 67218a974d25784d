"""The ``ieha`` command. Parses, validates, calls the library, prints; nothing else.

Nothing in the package imports this subpackage. Importing it must not start JAX's
backend (``main`` sets an XLA flag first).
"""

from .main import build_parser, compilation_cache_dir, entry, main
