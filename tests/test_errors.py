"""Library messages name parameters; each command line words them as its own flags."""

import pytest

from ndp_il.cli import main
from ndp_il.core.errors import (
    NdpError,
    OptionError,
    as_flag,
    as_lerobot_flag,
    message,
    param,
)
from ndp_il.core.seeding import check_seed


def test_a_marked_option_reads_as_the_parameter_in_python():
    err = OptionError(f"{param('max_steps')} must be >= 1; or pass {param('overwrite', True)}")
    assert str(err) == "max_steps must be >= 1; or pass overwrite=True"
    assert isinstance(err, NdpError)


def test_each_command_line_words_it_as_its_flag():
    err = OptionError(f"{param('max_steps')} 0; {param('overwrite', True)}; "
                      f"{param('device', 'cuda')}")
    assert message(err, as_flag) == "--max-steps 0; --overwrite; --device cuda"
    lerobot = OptionError(f"pass {param('env.camera', 'side')} or {param('env.task')}")
    assert message(lerobot, as_lerobot_flag) == "pass --env.camera=side or --env.task"
    assert str(lerobot) == "pass env.camera='side' or env.task"


def test_an_interpolated_value_is_never_reworded():
    path = "/data/{seed}/run"  # braces and option-like words in a user's path stay as given
    err = NdpError(f"{path} holds no episodes; {param('seed')} 3")
    assert str(err) == "/data/{seed}/run holds no episodes; seed 3"
    assert message(err, as_flag) == "/data/{seed}/run holds no episodes; --seed 3"


def test_a_library_check_names_the_parameter_and_the_cli_the_flag(tmp_path, capsys):
    with pytest.raises(OptionError, match="^seed must be an integer"):
        check_seed(-1)
    with pytest.raises(OptionError, match="^validation_seed must be"):
        check_seed(-1, "validation_seed")
    assert main(["collect", "--task", "pick", "--episodes", "1", "--camera", "side",
                 "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "ndp-il collect: error: --camera side needs --video"
    assert not (tmp_path / "d").exists()
