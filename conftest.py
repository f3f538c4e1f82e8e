"""Repository-wide pytest hooks: the JupyterLab browser tests run last, after nbval has executed
the notebooks (and filled the model cache they read)."""


def pytest_configure(config):
    config.addinivalue_line("markers", "browser: drives JupyterLab in headless Chromium (runs last)")


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.get_closest_marker("browser") is not None)   # stable: order kept otherwise
