"""Repository-wide pytest hooks.

- The notebooks train at a quarter of their step budgets under the test suite
  (``$PURPOSER_LITE_BUDGET``, read by ``purposer_lite.training.budget``; nbval's kernels inherit it):
  every notebook still trains, shows and asserts its results, and the suite fits in 15 minutes on
  2 CPU cores. ``PURPOSER_LITE_BUDGET=1 python -m pytest ...`` runs them at their full budgets.
- The JupyterLab browser tests run last, after nbval has executed the notebooks (and filled the
  model cache they read)."""
import os

os.environ.setdefault("PURPOSER_LITE_BUDGET", "0.25")


def pytest_configure(config):
    config.addinivalue_line("markers", "browser: drives JupyterLab in headless Chromium (runs last)")


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.get_closest_marker("browser") is not None)   # stable: order kept otherwise
