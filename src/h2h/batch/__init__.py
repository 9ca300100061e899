"""``h2h batch``: many sessions -> one LeRobot dataset, on Ray, on top of :mod:`h2h.convert`.

- :mod:`h2h.batch.sources`: SOURCES (session folders, manifests, importer dataset roots) -> session specs;
- :mod:`h2h.batch.worker`: one step of one session (plain functions; the stages know nothing of Ray);
- :mod:`h2h.batch.engine`: the Ray tasks, failure isolation, crash safety, the merged dataset;
- :mod:`h2h.batch.report`: the batch report and the corpus projection.
"""

from h2h.batch.sources import SessionSpec, collect_sources

__all__ = ["SessionSpec", "collect_sources"]
