from .backends import HNSWLinks, nlist_for, train_centroids
from .database import Database, build_database, encode_query, match_scores
from .encode import build_index
from .format import EF_SEARCH, KINDS, encoder_id
from .reranking import METHODS, rerank
from .store import SceneIndex

__all__ = [
    "Database",
    "EF_SEARCH",
    "HNSWLinks",
    "KINDS",
    "METHODS",
    "SceneIndex",
    "build_database",
    "build_index",
    "encode_query",
    "encoder_id",
    "match_scores",
    "nlist_for",
    "rerank",
    "train_centroids",
]
