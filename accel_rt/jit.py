"""Loading compiled (numba) kernels. Placeholder: the real loader (a one-line notice when
the cache is cold) comes from another branch."""


def load_compiled(module, what):
    import importlib

    m = importlib.import_module(module)
    m.warm()
    return m
