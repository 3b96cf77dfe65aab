import subprocess
import sys


def test_uncaught_error_lands_in_the_log_and_fails(tmp_path):
    log = tmp_path / "rule.log"
    code = (
        "from i3dmm.log import setup_logging\n"
        f"setup_logging({str(log)!r}, 'crop')\n"
        "raise ValueError(\"scan 'x': mesh is empty\")\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 1
    text = log.read_text()
    assert "scan 'x': mesh is empty" in text and "Traceback" in text
