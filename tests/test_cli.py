import subprocess
import sys

from PIL import Image

from ndp_il.cli import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ndp_il.cli", *args], capture_output=True,
                          text=True)


def test_help_lists_subcommands():
    out = run_cli("--help")
    assert out.returncode == 0
    assert "dmp-demo" in out.stdout


def test_dmp_demo_writes_a_png_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "demo.png"
    assert main(["dmp-demo", "--out", str(out), "--num", "3", "--seed", "1"]) == 0
    image = Image.open(out)
    assert image.format == "PNG" and image.size[0] > image.size[1] > 100
    before = out.read_bytes()
    result = run_cli("dmp-demo", "--out", str(out))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "already exists" in result.stderr
    assert "Traceback" not in result.stderr
    assert out.read_bytes() == before


def test_dmp_demo_is_reproducible(tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    main(["dmp-demo", "--out", str(a), "--seed", "7"])
    main(["dmp-demo", "--out", str(b), "--seed", "7"])
    assert Image.open(a).tobytes() == Image.open(b).tobytes()


def test_bad_values_give_one_line_errors(tmp_path):
    result = run_cli("dmp-demo", "--out", str(tmp_path / "x.png"), "--num", "0")
    assert result.returncode == 2 and "--num must be at least 1" in result.stderr
    assert "Traceback" not in result.stderr
    result = run_cli("dmp-demo", "--kernel", "cubic")
    assert result.returncode == 2 and "invalid choice" in result.stderr
    assert not (tmp_path / "x.png").exists()
