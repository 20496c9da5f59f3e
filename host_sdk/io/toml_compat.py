"""tomllib on every Python this package supports: the standard library's from 3.11, tomli on 3.10.

    from host_sdk.io.toml_compat import tomllib
"""

import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, as the tomli distribution (a dependency on 3.10 only)
    import tomli as tomllib

__all__ = ["tomllib"]
