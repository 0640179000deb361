"""scikit-learn's estimator checks that apply to estimators over shapes.

``check_estimator`` / ``parametrize_with_checks`` feed random 2-D arrays to ``fit``; matchers
take sequences of :class:`~ncpkit.Shape`, so those checks cannot run. The checks below are
the ones about the estimator *contract* (parameters, cloning, repr, tags), which hold for
every estimator whatever its input.
"""

import pickle

import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import (
    check_get_params_invariance,
    check_no_attributes_set_in_init,
    check_parameters_default_constructible,
    check_set_params,
)

from ncpkit import estimators

ESTIMATORS = [getattr(estimators, name) for name in estimators.__all__ if name != "BaseMatcher"]
MATCHERS = [cls for cls in ESTIMATORS if issubclass(cls, estimators.BaseMatcher)]


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_contract_checks(cls):
    est = cls()
    name = cls.__name__
    check_parameters_default_constructible(name, est)
    check_no_attributes_set_in_init(name, est)
    check_get_params_invariance(name, est)
    check_set_params(name, est)
    assert clone(est).get_params() == est.get_params()
    assert repr(est).startswith(name)
    pickle.loads(pickle.dumps(est))


@pytest.mark.parametrize("cls", MATCHERS, ids=lambda c: c.__name__)
def test_unfitted_matchers_refuse_to_match(cls):
    from sklearn.exceptions import NotFittedError

    from ncpkit.datasets import make_creatures

    with pytest.raises(NotFittedError):
        cls().match(make_creatures(2, 200, random_state=0))


def test_unfitted_aligner_refuses_to_transform():
    from sklearn.exceptions import NotFittedError

    from ncpkit.datasets import make_creatures

    with pytest.raises(NotFittedError):
        estimators.AxisAligner().transform(make_creatures(2, 200, random_state=0))
