import numpy as np
import pytest
from scipy.stats import norm

from pft import Trajectory
from pft.baselines import FeatureSpec, GMMRecognizer, HMMRecognizer, fit_cv
from pft.baselines.hmm import baum_welch
from pft.datasets.world2d import generate


@pytest.fixture(scope="module")
def static_demos():
    rng = np.random.default_rng(0)
    return {m: generate(m, 4, environment="static", noise=0.5, rng=rng) for m in ("left", "to_x", "cw")}


@pytest.fixture(scope="module")
def hmm(static_demos):
    train = {m: ts[:3] for m, ts in static_demos.items()}
    return HMMRecognizer(n_states=3, n_mix=2, rng=0).fit(train)


def _traj(eff, objects):
    """Effector path (n, 2) among fixed objects (name -> (2,))."""
    eff = np.asarray(eff, float)
    P = np.concatenate([eff[:, None], np.repeat(np.array(list(objects.values()))[None], len(eff), axis=0)], axis=1)
    return Trajectory.from_arrays(np.arange(len(eff)) * 0.5, P, names=["effector", *objects])


def test_features_by_hand():
    traj = _traj([[1.0, 1.0], [2.0, 1.0], [1.0, 2.0]], {"bin": [3.0, 1.0], "x": [1.0, 3.0]})
    spec = FeatureSpec(absolute=True, start=True, objects=("x",), frames=("bin",), velocity=True)
    F = spec.of_trajectory(traj)
    assert F.shape == (3, 10)
    # absolute, minus start, minus x, bin frame (start at origin, bin at (1, 0)), velocity (dt 0.5 s)
    np.testing.assert_allclose(F[1], [2, 1, 1, 0, 1, -2, 0.5, 0, 2, 0])
    np.testing.assert_allclose(F[2], [1, 2, 0, 1, 0, -1, 0, 0.5, -2, 2])
    np.testing.assert_allclose(F[0, -2:], [0, 0])


def test_orientation_and_discrete_features_offline_and_online_alike():
    from pft.baselines.hmm import OnlineFeatures
    P = np.zeros((3, 1, 3))
    P[:, 0, 0] = [0.0, 0.1, 0.3]
    q = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.6, 0.8, 0.0, 0.0]])   # one sign flip
    traj = Trajectory.from_arrays(np.arange(3) * 0.5, P, q[:, None], names=["effector"],
                                  D={"gripper": np.array([0, 1, 1])})
    spec = FeatureSpec(velocity=False, orientation=True, discrete=("gripper",))
    F = spec.of_trajectory(traj)
    assert F.shape == (3, 3 + 4 + 1)
    np.testing.assert_allclose(F[1, 3:7], [0.0, 1.0, 0.0, 0.0])   # −q in the first sample's hemisphere
    np.testing.assert_allclose(F[:, -1], [0, 1, 1])
    online = OnlineFeatures(spec, traj.initial_state())
    np.testing.assert_allclose(np.array([online(s) for s in traj.states()]), F)


def _hmmlearn(params):
    """The same model as an hmmlearn GMMHMM, the reference implementation."""
    from hmmlearn.hmm import GMMHMM
    S, M, D = params.means.shape
    ref = GMMHMM(n_components=S, n_mix=M, covariance_type="diag")
    ref.n_features = D
    ref.startprob_, ref.transmat_, ref.weights_ = params.start, params.trans, params.weights
    ref.means_, ref.covars_ = params.means, params.covars
    return ref


def test_online_forward_equals_hmmlearn_score(hmm, static_demos):
    traj = static_demos["cw"][3]
    X = hmm.scaler_(hmm.features.of_trajectory(traj))
    refs = [_hmmlearn(p) for p in hmm.models_]
    scorer = hmm.online(traj.initial_state())
    for n, state in enumerate(traj.states(), start=1):
        ll = scorer.update(state)
        assert scorer._log_alpha.shape == (3, 3)  # constant-size state: cost does not grow with n
        if n in (1, 7, len(traj)):
            np.testing.assert_allclose(ll, [r.score(X[:n]) for r in refs], rtol=1e-8)


def test_baum_welch_improves_likelihood_and_keeps_the_floor(static_demos):
    rng = np.random.default_rng(1)
    Xs = [FeatureSpec().of_trajectory(t) for t in static_demos["cw"]]
    Xs = [(X - 5.0) / 3.0 for X in Xs] + [rng.normal(size=(7, 4))]  # sequences of unequal length
    params = baum_welch(Xs, 3, 2, min_covar=1e-2, n_iter=15, tol=0.0, rng=0)
    assert params.means.shape == (3, 2, 4) and params.trans.shape == (3, 3)
    assert len(params.loglik) == 15
    np.testing.assert_allclose(params.trans.sum(axis=1), 1.0)
    np.testing.assert_allclose(params.weights.sum(axis=1), 1.0)
    assert np.all(np.isfinite(params.covars)) and params.covars.min() >= 1e-2
    assert np.all(np.diff(params.loglik) > -1e-6)  # EM never decreases the likelihood
    # the E step's likelihood of the 15th iteration's parameters is the 16th entry of a longer run
    total = sum(_hmmlearn(params).score(X) for X in Xs)
    again = baum_welch(Xs, 3, 2, min_covar=1e-2, n_iter=16, tol=0.0, rng=0)
    assert again.loglik[-1] == pytest.approx(total, rel=1e-9)


def test_baum_welch_floor_binds_on_a_collapsing_state():
    # a constant stretch makes one state's variance collapse to 0 without the floor
    X = np.concatenate([np.zeros((20, 2)), np.random.default_rng(0).normal(size=(20, 2))])
    params = baum_welch([X, X + 0.0], 2, 1, min_covar=0.05, n_iter=10, tol=0.0, rng=0)
    assert params.covars.min() == pytest.approx(0.05)


def test_hmm_recognizes_held_out_demos(hmm, static_demos):
    for label, ts in static_demos.items():
        s = hmm.score(ts[3])
        assert max(s, key=s.get) == label


def test_fit_cv_picks_from_the_grid(static_demos):
    train = {m: static_demos[m][:3] for m in ("left", "to_x")}
    model = fit_cv(train, n_states_grid=(2, 3), min_covar_grid=(1e-2, 1e-1), folds=3, n_mix=2, rng=0)
    assert set(model.cv_scores_) == {(2, 0.01), (2, 0.1), (3, 0.01), (3, 0.1)}
    best = max(model.cv_scores_, key=model.cv_scores_.get)
    assert (model.n_states, model.min_covar) == best
    assert model.labels_ == ["left", "to_x"]


def test_gmm_conditional_by_hand(static_demos):
    model = GMMRecognizer(max_components=3, rng=0).fit({m: ts[:3] for m, ts in static_demos.items()})
    assert all(1 <= k <= 3 for k in model.n_components_.values())
    gm_i = 0
    tau, x = np.full(3, 0.4), np.array([0.1, -0.2])
    got = model.log_conditional(tau, x)[gm_i]
    # rebuild p(tau, x) and p(tau) of label 0 from its (unpadded) parameters
    k = model.n_components_[model.labels_[gm_i]]
    w, mu, P = np.exp(model.log_w_[gm_i, :k]), model.means_[gm_i, :k], model.prec_chol_[gm_i, :k]
    z = np.array([0.4, 0.1, -0.2])
    joint = sum(wj * np.linalg.det(Pj) * np.exp(-0.5 * np.sum(((z - mj) @ Pj) ** 2)) / (2 * np.pi) ** 1.5
                for wj, mj, Pj in zip(w, mu, P))
    marginal = sum(wj * norm.pdf(0.4, mj[0], np.sqrt(vj)) for wj, mj, vj in zip(w, mu, model.t_var_[gm_i, :k]))
    assert got == pytest.approx(np.log(joint) - np.log(marginal), rel=1e-9)


def test_gmm_online_sum_and_recognition(static_demos):
    model = GMMRecognizer(max_components=4, rng=0).fit({m: ts[:3] for m, ts in static_demos.items()})
    traj = static_demos["to_x"][3]
    scorer = model.online(traj.initial_state())
    lls = [scorer.update(s).copy() for s in traj.states()]
    x0 = model.scaler_(model.features.of_trajectory(traj))[0]
    np.testing.assert_allclose(lls[0], model.log_conditional(np.zeros(3), x0))
    assert scorer.best(lls[-1]) == "to_x"


def test_validation():
    with pytest.raises(ValueError, match="demos"):
        HMMRecognizer().fit({})
    with pytest.raises(ValueError, match=r"demos\['a'\]"):
        GMMRecognizer().fit({"a": []})
    with pytest.raises(RuntimeError, match="fit"):
        HMMRecognizer().online(None)
    with pytest.raises(ValueError, match="at least one feature"):
        FeatureSpec(absolute=False, velocity=False)
    with pytest.raises(ValueError, match="min_covar"):
        HMMRecognizer(min_covar=0.0)
    one = {"a": generate("left", 1, rng=0)}
    with pytest.raises(ValueError, match="at least 2 demonstrations"):
        fit_cv(one)


def test_floored_m_step_keeps_a_state_no_sample_reaches():
    # start in state 0 with no way into state 1: hmmlearn's M step alone gives 0/0 for state 1
    from pft.baselines.hmm import _floored_gmmhmm
    X = np.random.default_rng(0).normal(size=(30, 2))
    model = _floored_gmmhmm(n_components=2, n_mix=2, min_covar=1e-2, covariance_type="diag", n_iter=3, tol=0.0,
                            params="stmcw", init_params="")
    model.n_features = 2
    model.startprob_, model.transmat_ = np.array([1.0, 0.0]), np.array([[1.0, 0.0], [0.5, 0.5]])
    model.weights_, model.means_ = np.full((2, 2), 0.5), np.array([[[0.0, 0.0], [1.0, 1.0]], [[5.0, 5.0], [6.0, 6.0]]])
    model.covars_ = np.ones((2, 2, 2))
    model.fit(X)
    np.testing.assert_allclose(model.transmat_[1], [0.5, 0.5])
    np.testing.assert_allclose(model.weights_[1], [0.5, 0.5])
    np.testing.assert_allclose(model.means_[1], [[5.0, 5.0], [6.0, 6.0]])
    np.testing.assert_allclose(model.covars_[1], 1.0)
    assert model.covars_[0].min() >= 1e-2
