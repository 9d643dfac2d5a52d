"""What setuptools reads beside pyproject.toml: the runtime's optional C speedups (docs/design.md, "Wire format").

`optional=True`: where no C compiler is, the install goes on without them and the runtime
takes its Python path, with the same results.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("swarmrt.runtime._speedups", ["swarmrt/runtime/_speedups.c"], optional=True)])
