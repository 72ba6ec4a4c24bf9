"""``igbt serve --no-auth`` is refused unless the host is a loopback address."""

import subprocess
import sys


def test_no_auth_refused_off_loopback():
    out = subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())",
         "serve", "--host", "0.0.0.0", "--port", "1", "--no-auth"],
        capture_output=True, text=True, timeout=60,
    )
    assert out.returncode == 2
    assert "loopback" in out.stderr
