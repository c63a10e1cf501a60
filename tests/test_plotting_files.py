"""Figure files: a CSV is not rewritten when its data moved by round-off only (``make
figures`` leaves tracked files alone when nothing changed), and is when they changed;
importing the plotting module leaves the user's matplotlib backend alone."""

import subprocess
import sys

import numpy as np

from camobs_jax.plotting import CSV_RTOL, write_csv


def test_round_off_keeps_the_file_and_a_change_rewrites_it(tmp_path):
    path = tmp_path / "fig.csv"
    t = np.linspace(0.0, 10.0, 301)
    cols = {"t": t, "fx": 800.0 + np.sin(t), "gap": np.where(t > 5, np.nan, t)}
    write_csv(path, cols)
    first = path.read_bytes()
    # 1e-11 relative: below the file's own 10 digits' meaning and CSV_RTOL.
    write_csv(path, {**cols, "fx": cols["fx"] * (1 + 1e-11)})
    assert path.read_bytes() == first
    # A real change (100x the tolerance) is written.
    write_csv(path, {**cols, "fx": cols["fx"] * (1 + 100 * CSV_RTOL)})
    assert path.read_bytes() != first
    # So are another column set, another length and NaN in a new place.
    for other in ({**cols, "fy": cols["fx"]}, {n: v[:-1] for n, v in cols.items()},
                  {**cols, "gap": np.where(t > 4, np.nan, t)}):
        write_csv(path, cols)
        before = path.read_bytes()
        write_csv(path, other)
        assert path.read_bytes() != before
    # What is written reads back as the data (to the format's 10 digits).
    write_csv(path, cols)
    back = np.genfromtxt(path, delimiter=",", names=True)
    np.testing.assert_allclose(back["fx"], cols["fx"], rtol=1e-9)


def test_importing_the_plotting_module_leaves_the_backend_alone(tmp_path):
    """The figures use matplotlib's object API: a user's backend (here svg) survives the
    import and a figure is still written."""
    code = ("import matplotlib; matplotlib.use('svg'); import numpy as np; import camobs_jax.plotting as p; "
            "print(matplotlib.get_backend()); t = np.linspace(0, 1, 5); "
            "p.plot_output_errors(t, {'a': np.zeros((5, 2))}, 'x', sys.argv[1])")
    path = tmp_path / "e.png"
    out = subprocess.run([sys.executable, "-c", "import sys; " + code, str(path)], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split()[0] == "svg"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
