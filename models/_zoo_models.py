"""Imported for their side effect of registering the ablation / baseline architectures:
``ldp-object`` (w/o PR), ``allpairs`` (w/o RB) and ``rd-gnn`` (RD-GNN baseline)."""

from . import allpairs, ldp_object, rd_gnn  # noqa: F401

__all__: list[str] = []
