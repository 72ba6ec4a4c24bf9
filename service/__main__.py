"""``python -m service``: serve the API with settings from the environment (``IGBT_*``)."""

from .main import run_server

if __name__ == "__main__":  # compute child processes (spawn) re-import this module as __mp_main__
    run_server()
