"""Takagi-Sugeno fuzzy gains, section 4: memberships, rules, and a cross-check with simpful."""

import contextlib
import io
import itertools
from importlib import resources

import numpy as np
import pytest

from swarm_agent.core import FuzzySystem, RuleBase, memberships
from swarm_agent.core.fuzzy import ERROR_SETS, N_RULES, WHEEL_SETS

ERROR_UNIVERSE = (0.8, 1.5, np.pi)
WHEEL_UNIVERSE = 2.2
INPUTS = ("ex", "ey", "eth", "vl", "vr")
OUTPUTS = ("lx", "ly", "lth")


def _shipped_rulebase_exists():
    return resources.files("swarm_agent.core").joinpath("data", "rulebase.json").is_file()


def _random_coefficients():
    rng = np.random.default_rng(601)
    return rng.uniform(-2.0, 2.0, size=(128, 3, 6)), ERROR_UNIVERSE, WHEEL_UNIVERSE


def _coefficients():
    """The shipped lambda2 coefficients if the rule base exists, else a seeded random array."""
    if _shipped_rulebase_exists():
        from swarm_agent.rulebase_io import load_rulebase

        fs = load_rulebase().lambda2
        return np.asarray(fs.coefficients), fs.error_universe, fs.wheel_universe
    return _random_coefficients()


@pytest.mark.parametrize("n_sets", [2, 4])
def test_memberships_sum_to_one_and_are_triangular(n_sets):
    rng = np.random.default_rng(602)
    U = 1.7
    x = np.concatenate([rng.uniform(-3 * U, 3 * U, 2000), [np.nan, np.inf, -np.inf, U, -U]])
    mu = memberships(x, U, n_sets)
    assert mu.shape == (x.size, n_sets)
    assert np.all((mu >= 0.0) & (mu <= 1.0))
    np.testing.assert_allclose(mu.sum(axis=1), 1.0, atol=1e-15)
    # At most two neighbouring sets fire at once.
    assert np.all((mu > 0.0).sum(axis=1) <= 2)
    # Peak 1 at the peaks, 0 for the other sets there.
    peaks = np.linspace(-U, U, n_sets)
    np.testing.assert_allclose(memberships(peaks, U, n_sets), np.eye(n_sets), atol=1e-15)
    # Triangular: each grade is the piecewise-linear tent through its peak.
    xs = rng.uniform(-U, U, 500)
    mu = memberships(xs, U, n_sets)
    for j in range(n_sets):
        tent = np.interp(xs, peaks, np.eye(n_sets)[j])
        np.testing.assert_allclose(mu[:, j], tent, atol=1e-14)
    # Halfway between two peaks, both grades are 1/2.
    mid = 0.5 * (peaks[:-1] + peaks[1:])
    mu_mid = memberships(mid, U, n_sets)
    for j in range(n_sets - 1):
        np.testing.assert_allclose(mu_mid[j, j:j + 2], [0.5, 0.5], atol=1e-15)
    # Outside the universe the input is clipped: the outermost set is fully on.
    np.testing.assert_allclose(memberships(np.array([5 * U, -5 * U]), U, n_sets)[:, [-1, 0]],
                               [[1.0, 0.0], [0.0, 1.0]])


def test_rule_base_has_128_rules_and_strengths_sum_to_one():
    assert N_RULES == 128 == len(ERROR_SETS) ** 3 * len(WHEEL_SETS) ** 2
    coef, eu, wu = _coefficients()
    fs = FuzzySystem(error_universe=eu, wheel_universe=wu, coefficients=coef)
    rng = np.random.default_rng(603)
    n = 1000
    errors = rng.uniform(-2.0, 2.0, (n, 3)) * np.array(eu)  # half of them outside
    wheels = rng.uniform(-2.0, 2.0, (n, 2)) * wu
    w, x1 = fs.regressors(errors, wheels)
    assert w.shape == (n, 128)
    assert np.all(w >= 0.0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-14)
    # x1 is the clipped, normalised input and a trailing 1.
    U = np.array([*eu, wu, wu])
    np.testing.assert_allclose(x1[:, :5], np.clip(np.column_stack([errors, wheels]), -U, U) / U)
    np.testing.assert_array_equal(x1[:, 5], 1.0)
    # Rule order is C order over (e_x, e_y, e_theta, v_L, v_R).
    mus = [memberships(np.column_stack([errors, wheels])[:, k], U[k], 2 if k < 3 else 4)
           for k in range(5)]
    for idx in itertools.product(range(2), range(2), range(2), range(4), range(4)):
        r = np.ravel_multi_index(idx, (2, 2, 2, 4, 4))
        expected = np.prod([mus[k][:, idx[k]] for k in range(5)], axis=0)
        np.testing.assert_allclose(w[:, r], expected, atol=1e-15)


def test_evaluate_is_the_weighted_average_of_linear_consequents():
    rng = np.random.default_rng(604)
    coef, eu, wu = _coefficients()
    fs = FuzzySystem(error_universe=eu, wheel_universe=wu, coefficients=coef)
    errors = rng.uniform(-1.0, 1.0, (50, 3)) * np.array(eu)
    wheels = rng.uniform(-1.0, 1.0, (50, 2)) * wu
    w, x1 = fs.regressors(errors, wheels)
    out = fs.evaluate(errors, wheels)
    for i in range(50):
        expected = sum(w[i, r] * coef[r] @ x1[i] for r in range(128))
        np.testing.assert_allclose(out[i], expected, atol=1e-12)
    # A constant consequent everywhere gives that constant.
    const = np.zeros((128, 3, 6))
    const[:, :, 5] = [0.3, 0.7, 1.1]
    fs_const = FuzzySystem(error_universe=eu, wheel_universe=wu, coefficients=const)
    np.testing.assert_allclose(fs_const.evaluate(errors, wheels), [[0.3, 0.7, 1.1]] * 50,
                               atol=1e-14)


def test_fuzzy_system_rejects_bad_construction():
    with pytest.raises(ValueError, match="shape"):
        FuzzySystem(error_universe=ERROR_UNIVERSE, wheel_universe=1.0,
                    coefficients=np.zeros((127, 3, 6)))
    bad = np.zeros((128, 3, 6))
    bad[3, 1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        FuzzySystem(error_universe=ERROR_UNIVERSE, wheel_universe=1.0, coefficients=bad)
    with pytest.raises(ValueError, match="universe"):
        FuzzySystem(error_universe=(1.0, 0.0, 1.0), wheel_universe=1.0,
                    coefficients=np.zeros((128, 3, 6)))


def test_rule_base_round_trips_through_dict():
    coef, eu, wu = _coefficients()
    fs = FuzzySystem(error_universe=eu, wheel_universe=wu, coefficients=coef)
    rb = RuleBase(lambda2=fs, lambda3=fs, meta={"k": 1})
    back = RuleBase.from_dict(rb.to_dict())
    np.testing.assert_array_equal(back.lambda2.coefficients, coef)
    assert back.lambda3.error_universe == tuple(float(u) for u in eu)
    assert back.meta == {"k": 1}


def _simpful_system(coef, eu, wu):
    """The same TS system in simpful: product t-norm, linear consequents on raw inputs."""
    import simpful as sf

    U = [*eu, wu, wu]
    with contextlib.redirect_stdout(io.StringIO()):  # simpful prints what it detects
        fs = sf.FuzzySystem(operators=["AND_PRODUCT"], show_banner=False, verbose=False)
        for k, name in enumerate(INPUTS):
            u = U[k]
            terms = ERROR_SETS if k < 3 else WHEEL_SETS
            peaks = np.linspace(-u, u, len(terms))
            width = peaks[1] - peaks[0]
            sets = [sf.FuzzySet(function=sf.Triangular_MF(a=float(p - width), b=float(p),
                                                          c=float(p + width)), term=term)
                    for p, term in zip(peaks, terms, strict=True)]
            fs.add_linguistic_variable(name, sf.LinguisticVariable(
                sets, universe_of_discourse=[-u, u]))
        rules = []
        for r, idx in enumerate(itertools.product(range(2), range(2), range(2), range(4),
                                                  range(4))):
            terms = [ERROR_SETS[idx[0]], ERROR_SETS[idx[1]], ERROR_SETS[idx[2]],
                     WHEEL_SETS[idx[3]], WHEEL_SETS[idx[4]]]
            antecedent = " AND ".join(f"({v} IS {t})" for v, t in zip(INPUTS, terms,
                                                                       strict=True))
            for o, out in enumerate(OUTPUTS):
                c = coef[r, o]
                # consequent on x / U, so the coefficient of the raw input is c / U
                expr = " + ".join(f"({float(c[j] / U[j])!r})*{INPUTS[j]}" for j in range(5))
                fname = f"f_{out}_{r}"
                fs.set_output_function(fname, f"{expr} + ({float(c[5])!r})")
                rules.append(f"IF {antecedent} THEN ({out} IS {fname})")
        fs.add_rules(rules)
    return fs


def _simpful_outputs(sfs, errors, wheels, *, all_outputs):
    """Infer with simpful: all three gains for the first ``all_outputs`` inputs, then one.

    simpful evaluates one Python expression per rule and output (~55 ms per input for all
    three outputs). After the first ``all_outputs`` inputs, each input is inferred for one
    output only, cycling through them, which is a third of the cost; every output is still
    compared on a third of the inputs. NaN marks the outputs not inferred.
    """
    out = np.full((errors.shape[0], 3), np.nan)
    for i in range(errors.shape[0]):
        for name, value in zip(INPUTS, [*errors[i], *wheels[i]], strict=True):
            sfs.set_variable(name, float(value))
        wanted = OUTPUTS if i < all_outputs else (OUTPUTS[i % 3],)
        res = sfs.Sugeno_inference(list(wanted))
        for o, name in enumerate(OUTPUTS):
            if name in wanted:
                out[i, o] = res[name]
    return out


def _cross_check(n_inputs, seed, coefficients, *, all_outputs):
    coef, eu, wu = coefficients
    ours = FuzzySystem(error_universe=eu, wheel_universe=wu, coefficients=coef)
    sfs = _simpful_system(coef, eu, wu)
    rng = np.random.default_rng(seed)
    # strictly inside the universes, where clipping is the identity
    errors = rng.uniform(-0.999, 0.999, (n_inputs, 3)) * np.array(eu)
    wheels = rng.uniform(-0.999, 0.999, (n_inputs, 2)) * wu
    expected = _simpful_outputs(sfs, errors, wheels, all_outputs=all_outputs)
    got = ours.evaluate(errors, wheels)
    done = np.isfinite(expected)
    assert done.sum() >= n_inputs
    # Both sum the same 128 products in double precision; the only differences are the
    # order of summation and simpful's division by the strength sum (1 up to rounding),
    # so 1e-9 is far above what can accumulate (observed ~2e-15 with coefficients up to ~20).
    assert np.max(np.abs(got[done] - expected[done])) <= 1e-9


@pytest.mark.slow  # tens of seconds on 2 cores: the slow tier (CI runs it)
def test_evaluate_matches_simpful_on_1000_inputs():
    # The shipped rule base if there is one, else seeded random coefficients. ~20 s.
    _cross_check(1000, 605, _coefficients(), all_outputs=100)


def test_evaluate_matches_simpful_random_coefficients():
    _cross_check(100, 606, _random_coefficients(), all_outputs=100)


@pytest.mark.skipif(not _shipped_rulebase_exists(), reason="no shipped rule base")
def test_shipped_outputs_share_one_gain_and_four_rules_are_constants():
    # docs/fuzzy.md: the teacher scales all bounds by one factor, so the three outputs of
    # each system are one gain; rules 76, 92, 108, 124 (e_x P, v_L VP, v_R VN) saw no data.
    from swarm_agent.rulebase_io import load_rulebase

    rb = load_rulebase()
    unseen = [76, 92, 108, 124]
    for fs, value in ((rb.lambda2, 1.9657), (rb.lambda3, 0.9828)):
        c = np.asarray(fs.coefficients)
        assert np.array_equal(c[:, 0], c[:, 1])
        assert np.array_equal(c[:, 0], c[:, 2])
        no_linear = np.flatnonzero(np.all(c[:, 0, :5] == 0.0, axis=1))
        assert no_linear.tolist() == unseen
        np.testing.assert_allclose(c[unseen, 0, 5], value, atol=5e-5)
        assert all(np.unravel_index(r, (2, 2, 2, 4, 4))[0::3] == (1, 3) for r in unseen)
        assert all(np.unravel_index(r, (2, 2, 2, 4, 4))[4] == 0 for r in unseen)
        # A robot spinning on the spot with e_x at the P end fires these rules only.
        u = np.asarray(fs.error_universe)
        for ey, eth in itertools.product((-1.0, 1.0), repeat=2):
            e = np.array([[u[0], ey * u[1], eth * u[2]]])
            w = np.array([[fs.wheel_universe, -fs.wheel_universe]])
            np.testing.assert_allclose(fs.evaluate(e, w), value, atol=5e-5)


def test_rule_base_tables_are_a_read_only_public_view(random_rulebase):
    """The compiled back-end reads the rule base through ``tables()``, not private fields."""
    import ast
    from pathlib import Path

    import swarm_agent.core.jit as jit_module

    tab = random_rulebase.tables()
    assert tab is not None
    assert tab.pair.shape == (3, 3, 64, 36)
    assert tab.error_peaks.shape == (6, 2)
    for arr in (tab.pair, tab.wheel_peaks, tab.error_universes, tab.error_peaks, tab.error_widths):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr.flat[0] = 1.0
    # the same numbers the float evaluator uses
    a, b = random_rulebase.lambda2, random_rulebase.lambda3
    assert tab.wheel_universe == a.wheel_universe
    np.testing.assert_array_equal(tab.error_universes, [*a.error_universe, *b.error_universe])
    tree = ast.parse(Path(jit_module.__file__).read_text())
    private = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)
               and n.attr.startswith("_") and not n.attr.startswith("__")
               and not (isinstance(n.value, ast.Name) and n.value.id == "self")}
    assert private <= {"_fields"}, private  # namedtuple's public _fields only (and its own)


def test_identify_reports_each_training_run_before_it_starts():
    from world_sim.identify import identify

    lines = []
    rb = identify(runs=(("E5", 0, 1.0),), dagger_rounds=1, progress=lines.append)
    assert isinstance(rb, RuleBase)
    runs = [ln for ln in lines if ln.startswith("run ")]
    assert runs == ["run 1/2: E5 seed 0, 1 s (oracle)", "run 2/2: E5 seed 0, 1 s (fuzzy)"]
    assert any(ln.startswith("round 0:") for ln in lines)


def test_check_compares_to_rounding_and_refuses_any_other_difference():
    # `swarm fuzzy identify --check`: BLAS rounds differently on another CPU (1e-9 here
    # between an Intel Xeon and an AMD EPYC), anything else is a real difference.
    import copy
    import json

    from swarm_agent.cli.fuzzy_cmd import CHECK_TOLERANCE, _largest_difference
    from swarm_agent.rulebase_io import load_rulebase

    shipped = json.loads(json.dumps(load_rulebase().to_dict()))
    assert _largest_difference(shipped, shipped) == 0.0
    nudged = copy.deepcopy(shipped)
    nudged["lambda2"]["coefficients"][0][0][0] += 2e-9
    assert _largest_difference(shipped, nudged) == pytest.approx(2e-9, rel=1e-3)
    assert _largest_difference(shipped, nudged) <= CHECK_TOLERANCE
    moved = copy.deepcopy(shipped)
    moved["lambda2"]["coefficients"][0][0][0] += 1e-3
    assert _largest_difference(shipped, moved) > CHECK_TOLERANCE
    renamed = copy.deepcopy(shipped)
    renamed["meta"]["procedure"] = "another"
    assert _largest_difference(shipped, renamed) is None
    shorter = copy.deepcopy(shipped)
    shorter["lambda3"]["coefficients"].pop()
    assert _largest_difference(shipped, shorter) is None


@pytest.mark.parametrize("n", [2, 21, 129, 1000, 4097])
def test_the_one_evaluator_agrees_with_the_definition_on_columns_and_floats(random_rulebase, n):
    """The one evaluator gives the definition, on columns and on floats.

    :func:`pair_gains` on numpy columns (robots grouped by wheel cell, 32 rules each) and
    on floats, one robot at a time, gives every rule summed (``FuzzySystem.evaluate``) up to
    the order of summation, ``atol = 1e-12``; inputs include NaN, infinities, values beyond
    the universes and wheel speeds exactly on the sets' peaks (cell edges).
    """
    from swarm_agent.core import xp_float, xp_numpy

    rb = random_rulebase
    rng = np.random.default_rng(n)
    n0 = max(n, 8)
    e2 = tuple(rng.normal(0.0, 1.0, n0) for _ in range(3))
    e3 = tuple(rng.normal(0.0, 1.0, n0) for _ in range(3))
    vl, vr = rng.uniform(-3.0, 3.0, n0), rng.uniform(-3.0, 3.0, n0)
    peaks = np.linspace(-WHEEL_UNIVERSE, WHEEL_UNIVERSE, 4)
    vl[:8] = [np.nan, np.inf, -np.inf, 1e9, *peaks]
    vr[:8] = [*peaks[::-1], np.nan, -np.inf, 0.0, peaks[1]]
    e2[0][:3] = [np.nan, np.inf, -1e300]
    e2, e3 = tuple(e[:n] for e in e2), tuple(e[:n] for e in e3)
    vl, vr = vl[:n], vr[:n]
    got2, got3 = xp_numpy.fuzzy(rb, e2, e3, vl, vr)
    ref2 = tuple(rb.lambda2.evaluate(np.column_stack(e2), np.column_stack([vl, vr])).T)
    ref3 = tuple(rb.lambda3.evaluate(np.column_stack(e3), np.column_stack([vl, vr])).T)
    for got, ref in ((got2, ref2), (got3, ref3)):
        for g, r in zip(got, ref, strict=True):
            assert g.shape == (n,)
            assert np.all(np.isfinite(g))
            np.testing.assert_allclose(g, r, rtol=0.0, atol=1e-12)
    for i in sorted({*range(min(n, 12)), n // 2, n - 1}):  # floats, one robot at a time
        s2, s3 = xp_float.fuzzy(rb, (float(e2[0][i]), float(e2[1][i]), float(e2[2][i])),
                                (float(e3[0][i]), float(e3[1][i]), float(e3[2][i])),
                                float(vl[i]), float(vr[i]))
        np.testing.assert_allclose([g[i] for g in got2], s2, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose([g[i] for g in got3], s3, rtol=0.0, atol=1e-12)
