"""The README's main job: ``igbt demo --until-done`` runs the service and streams the case study."""

import socket
import subprocess
import sys


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_demo_until_done(tmp_path):
    port = _free_port()
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", "demo", "--until-done",
         "--speed", "1e7", "--port", str(port)],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "final estimate" in proc.stdout
    assert "API docs: http://127.0.0.1:" in proc.stdout
    assert (tmp_path / "igbt-demo.db").exists()
    log = (tmp_path / "igbt-demo.log").read_text()
    assert '"status": 202' in log
