"""Correlative scan matching against a smoothed occupancy likelihood grid.

``likelihood`` builds the grid, ``search`` holds the config and the
discretised window both matchers share, ``correlative`` is the real-time
exhaustive matcher (Olson 2009) with the score-surface covariance, and
``branch_bound`` the wide-window branch-and-bound matcher (Hess et al. 2016)
with the saliency of its best peak.
"""

from .branch_bound import BranchBoundMatcher, SearchResult
from .correlative import match
from .likelihood import LikelihoodGrid
from .search import MatcherConfig

__all__ = ["BranchBoundMatcher", "LikelihoodGrid", "MatcherConfig", "SearchResult", "match"]
