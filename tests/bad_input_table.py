"""The error surface of the command line, one row per bad input.

Each row: an id, the argv of ``funnel-jax``, the files to create first (name → text or bytes), the
expected exit status, words the message must contain, and optionally environment variables and a
prepared dataset. Every row must leave the working directory exactly as it was (no file created,
changed or removed) and print no traceback. tests/test_bad_input.py runs them; the classes follow
the issue: 1 integrity, 2 duplicate axes, 3 outputs, 4 types, 5 memory, 6 spec values,
7 committed results, 8 newcomer friction.
"""
from __future__ import annotations

import dataclasses

SPEC = """name = "t"
chunk_size = 2
[base]
tf = 0.2
[base.params]
k2 = 30.0
[[axis]]
name = "k1"
values = [4.0, 8.0]
"""

TUNE = """name = "t"
[base]
controller = "lookahead"
tf = 0.2
[tune]
params = ["k1"]
steps = 2
learning_rate = 0.1
"""

# The prepared dataset ./ds: 2 runs in 2 chunks; k2 is swept with a single value.
DS = (SPEC.replace("chunk_size = 2", "chunk_size = 1").replace("[base.params]\nk2 = 30.0\n", "")
      + '[[axis]]\nname = "k2"\nvalues = [30.0]\n')
ZIP = SPEC + '[[axis]]\nnames = ["x0", "y0"]\n'


def spec(old: str = "", new: str = "", base: str = SPEC) -> str:
    if not old:
        return base + new
    assert old in base, old
    return base.replace(old, new, 1)


def tune(old: str = "", new: str = "") -> str:
    return spec(old, new, TUNE)


@dataclasses.dataclass
class Case:
    id: str
    argv: list[str]
    words: list[str]
    files: dict = dataclasses.field(default_factory=dict)
    code: int = 2
    env: dict = dataclasses.field(default_factory=dict)
    dataset: str | None = None  # "ds": a finished 2-chunk sweep of SPEC copied to ./ds first
    damage: str | None = None  # what to do to ./ds (see test_bad_input.damage)
    cls: int = 0


ROWS: list[Case] = []


def row(cls: int, id: str, argv, words, **kw) -> None:
    ROWS.append(Case(id, list(argv), [words] if isinstance(words, str) else list(words), cls=cls, **kw))


S = ["sweep", "s.toml", "--out", "out"]
T = ["tune", "t.toml", "--out", "tout", "--no-figures"]
M = ["map", "ds", "--x", "k1", "--y", "k2", "--out", "m.png"]

# ---- 1. integrity: a damaged dataset is a named error, never a traceback or a silent pass ----------
for dmg, words in [
    ("truncate1", ["chunk-000001.parquet", "damaged", "truncated"]),
    ("empty1", ["chunk-000001.parquet", "damaged"]),
    ("copy0over1", ["chunk-000001.parquet", "damaged"]),
    ("flipbyte1", ["chunk-000001.parquet", "sha256"]),
    ("stray", ["chunk-000007.parquet", "not a chunk of this sweep"]),
    ("garbage_manifest", ["_manifest.json", "unreadable"]),
    ("no_manifest", ["no _manifest.json"]),
    ("legacy_truncate1", ["chunk-000001.parquet", "not a readable parquet file"]),
    ("legacy_copy0over1", ["chunk-000001.parquet", "other runs"]),
]:
    row(1, f"map-{dmg}", M, words, dataset="ds", damage=dmg)
row(1, "map-dataset-missing", ["map", "nope", "--out", "m.png"], ["nope", "no such directory"])
row(1, "map-dataset-is-a-file", ["map", "s.toml", "--out", "m.png"], ["is a file"], files={"s.toml": SPEC})
row(1, "map-empty-dir", ["map", "ds", "--x", "k1", "--y", "k2", "--out", "m.png"], ["no _manifest.json"],
    dataset="ds", damage="only_dir")
row(1, "sweep-into-garbage-manifest", S[:2] + ["--out", "ds", "--resume"], ["_manifest.json", "unreadable"],
    files={"s.toml": DS}, dataset="ds", damage="garbage_manifest")
row(1, "sweep-resume-stray-chunk", S[:2] + ["--out", "ds", "--resume"],
    ["chunk-000007.parquet", "not a chunk of this sweep", "move it out"],
    files={"s.toml": DS}, dataset="ds", damage="stray")
row(1, "sweep-resume-list-manifest", S[:2] + ["--out", "ds", "--resume"],
    ["_manifest.json", "not a funnel-jax manifest"],
    files={"s.toml": DS}, dataset="ds", damage="list_manifest")
row(1, "map-list-manifest", M, ["_manifest.json", "not a funnel-jax manifest"], dataset="ds", damage="list_manifest")
row(1, "sweep-claimed-by-live-writer", S[:2] + ["--out", "ds", "--resume"], ["being computed by another", "--resume"],
    files={"s.toml": DS}, dataset="ds", damage="claimed_live")
row(1, "sweep-resume-another-spec", S[:2] + ["--out", "ds", "--resume"], ["holds another sweep"],
    files={"s.toml": spec("k2 = 30.0", "k2 = 31.0")}, dataset="ds")

# ---- 2. two axes (or names) on one field ---------------------------------------------------------
for a, b in [("k1", "controller.k1"), ("k1", "k1[0]"), ("k1[1]", "controller.k1[1]"), ("k1", "k1"),
             ("controller.k1", "k1[1]"), ("x0", "scenario.x0")]:
    row(2, f"sweep-axes-{a}-{b}", S, ["both set" if a != b else "appears twice", "one axis"],
        files={"s.toml": spec("values = [4.0, 8.0]\n",
                              f'values = [4.0, 8.0]\n[[axis]]\nname = "{b}"\nvalues = [1.0, 2.0]\n',
                              base=SPEC.replace('name = "k1"', f'name = "{a}"'))})
row(2, "sweep-zipped-names-same-field", S, ["both set", "controller.k1"],
    files={"s.toml": spec('name = "k1"\nvalues = [4.0, 8.0]',
                          'names = ["k1", "controller.k1"]\nvalues = [[4.0, 4.0]]')})
row(2, "tune-params-k1-controller.k1", T, ["both set"],
    files={"t.toml": tune('params = ["k1"]', 'params = ["k1", "controller.k1"]')})
row(2, "tune-params-k1-k1[0]", T, ["both set"], files={"t.toml": tune('params = ["k1"]', 'params = ["k1", "k1[0]"]')})
row(2, "tune-robust-duplicate", T, ["robust", "both set"],
    files={"t.toml": tune(new='[[robust]]\nname = "psi0"\nvalues = [0.0]\n'
                              '[[robust]]\nname = "scenario.psi0"\nvalues = [0.1]\n')})
row(2, "tune-param-also-robust", T, ["tune.params and robust"],
    files={"t.toml": tune(new='[[robust]]\nname = "k1[0]"\nvalues = [3.0, 4.0]\n')})

# ---- 3. outputs checked first ----------------------------------------------------------------------
row(3, "simulate-out-is-dir", ["simulate", "--tf", "1", "--out", "d"], ["--out", "is a directory"],
    files={"d/keep": "x"})
row(3, "simulate-out-under-file", ["simulate", "--tf", "1", "--out", "f/run.parquet"], ["is a file, not a directory"],
    files={"f": "x"})
row(3, "simulate-out-read-only", ["simulate", "--tf", "1", "--out", "/proc/funnel-jax/run.parquet"], ["cannot write"])
row(3, "simulate-out-empty", ["simulate", "--tf", "1", "--out", ""], ["expected a file path"])
row(3, "simulate-plot-onto-file", ["simulate", "--tf", "1", "--out", "run.parquet", "--plot", "f"],
    ["--plot", "is a file"], files={"f": "x"})
row(3, "simulate-plot-read-only", ["simulate", "--tf", "1", "--out", "run.parquet", "--plot", "/proc/funnel-jax-figs"],
    ["--plot", "cannot write"])
row(3, "sweep-out-is-file", S, ["--out", "is a file"], files={"s.toml": SPEC, "out": "x"})
row(3, "sweep-out-under-file", S[:3] + ["f/out"], ["is a file, not a directory"], files={"s.toml": SPEC, "f": "x"})
row(3, "sweep-out-read-only", S[:3] + ["/proc/funnel-jax-out"], ["cannot write"], files={"s.toml": SPEC})
row(3, "sweep-out-foreign-content", S, ["holds no funnel-jax sweep"], files={"s.toml": SPEC, "out/notes.txt": "mine"})
row(3, "tune-out-is-file", T, ["--out", "is a file"], files={"t.toml": TUNE, "tout": "x"})
row(3, "tune-out-read-only", T[:3] + ["/proc/funnel-jax-tune"], ["cannot write"], files={"t.toml": TUNE})
row(3, "reproduce-out-is-file", ["reproduce", "--tf", "2", "--out", "f"], ["is a file"], files={"f": "x"})
row(3, "reproduce-out-read-only", ["reproduce", "--tf", "2", "--out", "/proc/funnel-jax-paper"], ["cannot write"])
for tf, words in [("0", "--tf 0.0: must be > 0"), ("nan", "--tf nan"), ("inf", "--tf inf"),
                  ("-3", "--tf -3.0"), ("abc", "invalid float value")]:
    row(3, f"reproduce-tf-{tf}", ["reproduce", "--tf", tf, "--out", "p"], [words])
row(3, "reproduce-log-interval-not-dividing", ["reproduce", "--tf", "1", "--log-interval", "0.3", "--out", "p"],
    ["tf / log_interval"])
row(3, "reproduce-log-interval-0", ["reproduce", "--tf", "1", "--log-interval", "0", "--out", "p"],
    ["--log-interval 0.0: must be"])
row(3, "reproduce-plant-unknown", ["reproduce", "--plants", "boat"], ["unknown plant 'boat'", "registered"])
row(3, "map-out-is-dir", M[:-1] + ["d.png"], ["is a directory"], dataset="ds", files={"d.png/keep": "x"})
row(3, "map-out-bad-format", M[:-1] + ["m.xyz"], ["expected a file name ending in"], dataset="ds")
row(3, "map-out-read-only", M[:-1] + ["/proc/funnel-jax.png"], ["cannot write"], dataset="ds")
row(3, "bench-out-is-file", ["bench", "--quick", "--out", "f"], ["is a file"], files={"f": "x"})

# ---- 4. types: booleans and strings are not numbers; norm_times is a list of times in [0, tf] -----
for key, val, words in [("dt", "true", "dt = True: expected a number"), ("tf", "true", "tf = True"),
                        ("tf", '"20"', "tf = '20'"), ("norm_times", "[-5.0]", "norm_times"),
                        ("norm_times", "5.0", "norm_times"), ("norm_times", "[true]", "norm_times"),
                        ("norm_times", "[0.5]", "outside [0, tf = 0.2]"), ("norm_times", "[0.1, 0.1]", "distinct"),
                        ("norm_times", '["a"]', "norm_times"), ("plant", "5", "plant=5 must be a name")]:
    row(4, f"sweep-base-{key}-{val}", S, [words], files={"s.toml": spec("tf = 0.2\n", f"tf = 0.2\n{key} = {val}\n")
                                                         if key != "tf" else spec("tf = 0.2", f"tf = {val}")})
for val in ("true", '"5"', "[true, 1.0]"):
    row(4, f"sweep-param-k1-{val}", S, ["controller.k1", "expected a number"],
        files={"s.toml": spec("k2 = 30.0", f"k2 = 30.0\nk1 = {val}")})
row(4, "sweep-axis-values-bool", S, ["expected a number"], files={"s.toml": spec("[4.0, 8.0]", "[true, 8.0]")})
for text, words in [("psi0=pi/0", "division by zero"), ("psi0=pi/x", "not a number"), ("k1=abc", "not a number"),
                    ("k1=", "empty value"), ("k1=1,2,3", "expected 1 or 2 numbers"),
                    ("k1=nan", "outside the allowed range"),
                    ("tf=5", "unknown parameter 'tf'")]:
    row(4, f"simulate-set-{text}", ["simulate", "--tf", "1", "--set", text, "--out", "r.parquet"], [words])
for text, words in [("[run]\ndt = true\n", "dt = True"),
                    ("[controller]\nk1 = true\n", "controller.k1: expected a number"),
                    ("[run]\nnorm_times = [-1.0]\n", "norm_times"),
                    ("[run]\nnorm_times = [5.0]\n", "outside [0, tf = 1]"),
                    ("[run]\nnorm_times = 0.5\n", "norm_times"), ("[run]\ncolour = 1\n", "unknown keys"),
                    ("run = 5\n", "'run' must be a table"),
                    ("controller = 5\n", "unexpected key 'controller'; expected tables"),
                    ("[controller\n", "not valid TOML"), (b"[controller]\nk1 = 6.0 # \xff\n", "not UTF-8")]:
    row(4, f"simulate-params-{text[:28]!r}", ["simulate", "--params", "p.toml", "--tf", "1", "--out", "r.parquet"],
        [words], files={"p.toml": text})
row(4, "sweep-params-file-not-utf8", S, ["params_file", "not UTF-8"],
    files={"s.toml": spec("[base]\n", '[base]\nparams_file = "p.toml"\n'),
           "p.toml": b"[controller]\nk1 = 6.0 # \xff\n"})
row(4, "sweep-params-file-is-dir", S, ["params_file", "is a directory"],
    files={"s.toml": spec("[base]\n", '[base]\nparams_file = "d"\n'), "d/keep": "x"})
row(4, "simulate-params-is-dir", ["simulate", "--params", "d", "--out", "r.parquet"], ["is a directory"],
    files={"d/keep": "x"})
for key, val, words in [("learning_rate", "true", "tune.learning_rate = True: expected a number"),
                        ("learning_rate", "0.0", "must be > 0"), ("learning_rate", '"0.1"', "expected a number"),
                        ("steps", "true", "tune.steps = True: expected an integer"),
                        ("steps", "2.5", "expected an integer"),
                        ("clip_norm", "true", "tune.clip_norm"), ("clip_norm", "-1.0", "must be > 0"),
                        ("truncate_blocks", "true", "tune.truncate_blocks"),
                        ("checkpoint", '"yes"', "expected true or false"),
                        ("max_bad_steps", "0", "tune.max_bad_steps"), ("block_steps", "true", "tune.block_steps")]:
    row(4, f"tune-{key}-{val}", T, [words],
        files={"t.toml": tune("learning_rate = 0.1", f"{key} = {val}") if key == "learning_rate" else
               tune("steps = 2", f"{key} = {val}") if key == "steps" else
               tune("steps = 2", f"steps = 2\n{key} = {val}")})
row(4, "tune-loss-weight-bool", T, ["loss.safety"], files={"t.toml": tune(new="[loss]\nsafety = true\n")})

# ---- 5. memory is bounded before anything is allocated ---------------------------------------------
row(5, "simulate-tf-1e9", ["simulate", "--tf", "1e9", "--out", "r.parquet"], ["needs an estimated", "shorten --tf"])
row(5, "simulate-over-limit", ["simulate", "--tf", "60", "--out", "r.parquet"], ["needs an estimated", "of memory"],
    env={"FUNNEL_JAX_MEMORY_MB": "100"})
row(5, "simulate-memory-env-not-a-number", ["simulate", "--tf", "1", "--out", "r.parquet"], ["FUNNEL_JAX_MEMORY_MB"],
    env={"FUNNEL_JAX_MEMORY_MB": "lots"})
row(5, "reproduce-tf-1e7", ["reproduce", "--tf", "1e7", "--out", "p"], ["needs an estimated", "shorten --tf"])
row(5, "sweep-chunk-over-memory", S, ["one chunk of 65536 runs", "lower chunk_size"],
    files={"s.toml": spec("chunk_size = 2", "chunk_size = 65536").replace("values = [4.0, 8.0]",
                                                                          "linspace = [1.0, 9.0, 65536]")},
    env={"FUNNEL_JAX_MEMORY_MB": "2000"})
row(5, "tune-over-memory", T, ["tuning", "needs an estimated"],
    files={"t.toml": tune("tf = 0.2", "tf = 100.0").replace("[tune]", "[tune]\ncheckpoint = false")},
    env={"FUNNEL_JAX_MEMORY_MB": "600"})

# ---- 6. spec values ----------------------------------------------------------------------------------
for samp, words in [("lhs = { low = [0.0, 0.0, 0.0], high = [1.0, 1.0], n = 4 }", "expected 1 or 2 numbers"),
                    ('lhs = { low = "a", high = [1.0, 1.0], n = 4 }', "expected a number"),
                    ("lhs = { low = [0.0, true], high = [1.0, 1.0], n = 4 }", "expected a number"),
                    ("random = { low = 0.0, high = 1.0, n = 4, seed = -1 }", "seed must be an integer ≥ 0"),
                    ('sobol = { low = 0.0, high = 1.0, n = 4, seed = "a" }', "seed must be an integer ≥ 0"),
                    ("random = { low = 0.0, high = 1.0, n = 4, seed = 1.5 }", "seed must be an integer ≥ 0"),
                    ("random = { low = 0.0, high = 1.0, n = 4, seed = true }", "seed must be an integer ≥ 0"),
                    ("random = { low = 1.0, high = 0.0, n = 4 }", "high must be > low"),
                    ("random = { low = 0.0, high = inf, n = 4 }", "must be finite"),
                    ("random = { low = 0.0, high = 1.0, n = 0 }", "n must be an integer ≥ 1"),
                    ("random = { low = 0.0, high = 1.0 }", "missing 'n'"),
                    ("lhs = [0.0, 1.0]", "expected a table")]:
    row(6, f"sweep-sampler-{samp}", S, [words], files={"s.toml": ZIP + samp + "\n"})
for old, new, words in [("[base.params]\nk2 = 30.0", "params = 5", "base.params: expected a table"),
                        ("[[axis]]", "axis = 5\n[[xaxis]]", "unknown key 'xaxis'"),
                        ("chunk_size = 2", "chunk_size = true", "chunk_size"),
                        ("chunk_size = 2", "chunk_size = 2097152", "chunk_size"),
                        ('name = "t"', 'name = "a b"', "must be letters"),
                        ("values = [4.0, 8.0]", "linspace = [1.0, 2.0, 0]", "num must be an integer ≥ 1"),
                        ("values = [4.0, 8.0]", "logspace = [1.0, 2.0]", "expected [start, stop, num]"),
                        ("values = [4.0, 8.0]", "values = []", "non-empty list"),
                        ("values = [4.0, 8.0]", "values = [4.0]\nlinspace = [1.0, 2.0, 3]", "exactly one of"),
                        ("[base]", "[base]\nplnt = 'vessel'", "did you mean 'plant'")]:
    row(6, f"sweep-spec-{new[:30]}", S, [words], files={"s.toml": spec(old, new)})
row(6, "sweep-spec-not-utf8", S, ["not UTF-8"], files={"s.toml": SPEC.encode() + b"# \xe9t\xe9\n"})
row(6, "sweep-spec-is-dir", ["sweep", "d", "--out", "out"], ["is a directory"], files={"d/keep": "x"})
row(6, "sweep-spec-missing", ["sweep", "missing.toml"], ["cannot read spec", "No such file"])
row(6, "sweep-spec-bad-toml", S, ["not valid TOML"], files={"s.toml": "name = \n"})
row(6, "sweep-actuator-output-unknown", S, ["actuator_output='stage'", "held, stagewise"],
    files={"s.toml": spec("tf = 0.2", 'tf = 0.2\ncontrol = "sampled"\nactuator = "lag"\nactuator_output = "stage"')})
row(6, "sweep-current-switch-error-controlled", S, ["current_switch='located'", "stepsize='constant'"],
    files={"s.toml": spec("tf = 0.2", 'tf = 0.2\nintegrator = "tsit5"\nstepsize = "pi"\ncurrent_switch = "located"')})
row(6, "sweep-actuator-output-continuous", S, ["actuator_output='stagewise'", "control='sampled'"],
    files={"s.toml": spec("tf = 0.2", 'tf = 0.2\nactuator_output = "stagewise"')})
row(6, "sweep-verify-refine-1", S, ["verify.refine=1", "[2, 64]"], files={"s.toml": SPEC + "[verify]\nrefine = 1\n"})
row(6, "sweep-verify-unknown-key", S, ["unknown key 'refin'", "refine"],
    files={"s.toml": SPEC + "[verify]\nrefin = 2\n"})
row(6, "sweep-verify-integrator", S, ["rk5"], files={"s.toml": SPEC + "[verify]\nintegrator = 'rk5'\n"})
row(6, "sweep-verify-not-table", S, ["verify: expected a table"],
    files={"s.toml": SPEC.replace('name = "t"', 'name = "t"\nverify = 2')})
row(6, "sweep-verify-chaos-time-late", S, ["verify.chaos_times", "0.5 s", "[0, 0.2) s"],
    files={"s.toml": SPEC + "[verify]\nchaos_times = [0, 0.5]\n"})
row(6, "sweep-verify-chaos-times-repeated", S, ["verify.chaos_times", "distinct times ≥ 0 s"],
    files={"s.toml": SPEC + "[verify]\nchaos_times = [0.1, 0.1]\n"})
row(6, "sweep-verify-chaos-times-adaptive", S, ["verify.chaos_times", "fixed steps"],
    files={"s.toml": spec("tf = 0.2", 'tf = 0.2\nintegrator = "tsit5"\nstepsize = "pi"')
           + "[verify]\nchaos_times = [0, 0.1]\n"})
row(6, "sweep-verify-chaos-time-at-tf", S, ["verify.chaos_times: 0.195 s", "every 0.01 s", "≤ 0.19 s"],
    files={"s.toml": SPEC + "[verify]\nchaos_times = [0, 0.195]\n"})
row(6, "sweep-verify-chaos-times-one-log-time", S, ["0.101 s and 0.105 s both apply at 0.11 s", "keep one"],
    files={"s.toml": SPEC + "[verify]\nchaos_times = [0.101, 0.105]\n"})
row(6, "sweep-step-setting-without-pi", S, ["rtol is read only by the error-controlled mode", 'stepsize = "pi"'],
    files={"s.toml": spec("tf = 0.2", "tf = 0.2\nrtol = 1e-4")})
row(6, "simulate-verify-refine-0", ["simulate", "--tf", "1", "--verify", "--verify-refine", "0"],
    ["--verify-refine=0", "[2, 64]"])
row(6, "sweep-shard-out-of-range", S + ["--shard", "3/2"], ["--shard '3/2'"], files={"s.toml": SPEC})
row(6, "sweep-shard-garbage", S + ["--shard", "x"], ["expected I/N"], files={"s.toml": SPEC})
row(6, "sweep-address-without-ray", S + ["--address", "auto"], ["--address is for --executor ray"],
    files={"s.toml": SPEC})
row(6, "cpu-devices-beyond-cores", ["--cpu-devices", "100000", "sweep", "s.toml"], ["--cpu-devices 100000", "CPU core"],
    files={"s.toml": SPEC})
row(5, "cpu-devices-beyond-memory", ["--cpu-devices", "1", "sweep", "s.toml"],
    ["--cpu-devices 1", "needs an estimated"], files={"s.toml": SPEC}, env={"FUNNEL_JAX_MEMORY_MB": "10"})
row(6, "cpu-devices-0", ["--cpu-devices", "0", "sweep", "s.toml"], ["--cpu-devices 0: must be ≥ 1"],
    files={"s.toml": SPEC})
for old, new, words in [('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer = "clip_by_global_norm"',
                         "not an optimiser that takes a learning rate"),
                        ('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer = "adamm"', "not an optax optimiser"),
                        ('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer = "lbfgs"',
                         "not an optimiser that takes"),
                        ('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer = 5', "not an optax optimiser"),
                        ('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer_args = { momentum = 0.9 }',
                         "takes no 'momentum'"),
                        ('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer_args = { b1 = "x" }',
                         "expected a number"),
                        ('learning_rate = 0.1', 'learning_rate = 0.1\noptimizer_args = 5', "expected a table"),
                        ('params = ["k1"]', 'params = ["k1"]\nbounds = { k1 = "abc" }', "expected [low, high]"),
                        ('params = ["k1"]', 'params = ["k1"]\nbounds = { k1 = ["a", "b"] }', "expected a number"),
                        ('params = ["k1"]', 'params = ["k1"]\nbounds = { k1 = [5.0, 1.0] }', "must be < high"),
                        ('params = ["k1"]', 'params = ["k1"]\nbounds = { k1 = [-1.0, 1.0] }',
                         "outside the allowed range"),
                        ('params = ["k1"]', 'params = ["k1"]\nbounds = { k2 = [1.0, 2.0] }', "unknown key 'k2'"),
                        ('params = ["k1"]', 'params = ["m_u"]', "give bounds for 'm_u'"),
                        ('params = ["k1"]', 'params = "k1"', "expected a non-empty list"),
                        ('params = ["k1"]', 'params = []', "expected a non-empty list"),
                        ('params = ["k1"]', 'params = ["kk1"]', "did you mean 'k1'"),
                        ("", "[loss]\nreduce = \"softmax\"\ntemperature = 0.0\n",
                         "loss.temperature = 0.0: must be > 0"),
                        ("", "[loss]\ntemperature = -1.0\n", "loss.temperature"),
                        ("", "[loss]\nreduce = \"max\"\n", "'mean' or 'softmax'"),
                        ("", "[loss]\nsafety = -1.0\n", "must be ≥ 0"),
                        ("[base]", "robust = 5\n[base]", "robust: expected an array of tables"),
                        ("", "[[robust]]\nname = \"k2\"\nvalues = [-1.0]\n", "controller.k2 = -1"),
                        ('[tune]\n', 'tune = 5\n[tunex]\n', "unknown key 'tunex'")]:
    row(6, f"tune-spec-{new[-40:]}", T, [words], files={"t.toml": tune(old, new)})
row(6, "tune-steps-0", T + ["--steps", "0"], ["--steps 0 must be ≥ 1"], files={"t.toml": TUNE})
row(6, "tune-log-every-0", T + ["--log-every", "0"], ["--log-every 0"], files={"t.toml": TUNE})
row(6, "tune-resume-without-state", T + ["--resume"], ["holds no saved tuning state"], files={"t.toml": TUNE})
row(6, "tune-resume-and-force", T + ["--resume", "--force"], ["give one of them"], files={"t.toml": TUNE})
row(6, "tune-spec-not-utf8", T, ["not UTF-8"], files={"t.toml": b"name = \"\xff\"\n"})
for mark, words in [("1,2,3", "expected two finite numbers"), ("a,b", "expected two numbers"), ("nan,1", "finite")]:
    row(6, f"map-mark-{mark}", M + ["--mark", mark], [words], dataset="ds")
row(6, "map-x-equals-y", ["map", "ds", "--x", "k1", "--y", "k1", "--out", "m.png"], ["both 'k1'"], dataset="ds")
row(6, "map-column-not-swept", ["map", "ds", "--x", "k1", "--y", "iae_1", "--out", "m.png"], ["not a swept column"],
    dataset="ds")
row(6, "map-column-absent", ["map", "ds", "--x", "k1", "--y", "zz", "--out", "m.png"], ["'zz' is not a swept column"],
    dataset="ds")
row(6, "map-single-valued", ["map", "ds", "--x", "k1", "--y", "k2", "--out", "m.png"], ["single value"], dataset="ds")
for args, words in [(["--device", "gpu", "--budget", "nan"], "--budget nan"), (["--budget", "0"], "--budget 0.0"),
                    (["--budget", "-5"], "--budget -5.0"), (["--budget", "inf"], "--budget inf"),
                    (["--dry-run"], "--dry-run goes with --device gpu"),
                    (["--quick", "--device", "gpu"], "--quick is for the CPU"),
                    (["--device", "tpu"], "invalid choice: 'tpu'")]:
    row(6, f"bench-{'-'.join(args)}", ["bench", *args, "--out", "b"], [words])
row(6, "bench-work-precision-unknown-method", ["bench", "--work-precision", "wp", "--methods", "rk5"],
    ["--work-precision: unknown method 'rk5'", "ros23"])
row(6, "bench-methods-without-work-precision", ["bench", "--methods", "rk4"], ["--methods goes with --work-precision"])
row(6, "bench-work-precision-budget-0", ["bench", "--work-precision", "wp", "--budget", "0"], ["--budget 0.0"])

# ---- 7. committed (full) results are never replaced by a smaller run -------------------------------
row(7, "bench-quick-over-full", ["bench", "--quick", "--out", "b"], ["holds a full bench", "--force"],
    files={"b/bench.json": '{"command": "funnel-jax bench"}\n', "b/bench.md": "# full\n"})
row(7, "reproduce-short-over-full", ["reproduce", "--tf", "2", "--out", "p"],
    ["holds a summary made with other settings", "--force"],
    files={"p/summary.csv": "plant,controller\nvessel,paper\n",
           "p/summary.md": "Generated by `funnel-jax reproduce --tf 1800`"})
row(7, "reproduce-subset-over-full", ["reproduce", "--tf", "1800", "--plants", "vessel", "--out", "p"],
    ["other settings"], files={"p/summary.csv": "plant,controller\nvessel,paper\ndesign-model,paper\n",
                               "p/summary.md": "Generated by `funnel-jax reproduce --tf 1800`"})
row(7, "tune-over-finished", T, ["already holds a tuning", "--resume", "--force"],
    files={"t.toml": TUNE, "tout/best.toml": "[controller]\nk1 = 8.0\n"})
row(7, "sweep-over-partial-without-resume", S[:2] + ["--out", "ds"], ["pass --resume"], files={"s.toml": DS},
    dataset="ds", damage="remove1")
row(7, "sweep-over-another-sweep", S[:2] + ["--out", "ds"], ["holds another sweep"],
    files={"s.toml": spec("k2 = 30.0", "k2 = 32.0")}, dataset="ds")

# ---- 8. newcomer friction ------------------------------------------------------------------------------
row(8, "simulate-params-missing", ["simulate", "--params", "tuned.toml", "--out", "r.parquet"],
    ["no such file 'tuned.toml'"])
row(8, "simulate-unknown-name-hint", ["simulate", "--set", "k3=1", "--out", "r.parquet"], ["did you mean 'k2'"])
row(8, "simulate-rho-inf", ["simulate", "--set", "rho_inf=30", "--out", "r.parquet"],
    ["rho_inf must be < metrics.rho_0"])
row(8, "no-command", [], ["required: command"])
row(8, "unknown-command", ["simulat"], ["invalid choice: 'simulat'"])
