"""Comparison methods of thesis chapter 7.

:mod:`pft.baselines.hmm`
    the GMM-emission HMM recognizer of Martin et al. (3 states, 6 mixtures),
    scored online with an incremental forward algorithm, and :func:`fit_cv`
    choosing its state count and covariance floor by cross-validation.
:mod:`pft.baselines.gmm`
    the BIC-sized Gaussian mixture over (time, position) of Mühlig et al.

The GMM needs scikit-learn (the ``bench`` extra); the HMMs are trained by
hmmlearn. Other baselines
(``pft.baselines.nearest``, ``pft.baselines.lr_hmm``) are imported by their
full module path.
"""

from .gmm import GMMRecognizer, OnlineGMM
from .hmm import FeatureSpec, HMMRecognizer, OnlineHMM, fit_cv

__all__ = ["FeatureSpec", "GMMRecognizer", "HMMRecognizer", "OnlineGMM", "OnlineHMM", "fit_cv"]
