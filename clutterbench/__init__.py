"""clutterbench: safe object retrieval from clutter — datasets, model zoo, evaluator."""

__version__ = "0.1.0"
