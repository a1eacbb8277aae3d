"""DEVA's memory (XMem's design, as DEVA's inference keeps it): read-out and the three stores.

Read-out: the similarity of memory element n to query pixel m is the anisotropic L2
    s(n, m) = -shrinkage_n * sum_c selection_cm (key_cn - query_cm)^2 / sqrt(C_k),
each query keeps its top-k memory elements, softmax over those, and reads the memory values as
that weighted sum.

Stores, per "bucket" (the objects that first appeared in the same frame share one, with the keys of
every memory frame since then):
* working memory: keys, shrinkage, selection, one value tensor per object, and usage counts;
* long-term memory: prototypes consolidated from the working memory once it holds
  `max_mid_term_frames` frames: the `num_prototypes` most used elements of the middle frames become
  prototype keys, their values and shrinkage a softmax-weighted mix of those frames (no top-k), and
  those frames leave the working memory (the first frame and the last min - 1 stay). Past
  `max_long_term_elements` the least used prototypes are dropped first (usage / age).
* sensory memory: one hidden state per object, updated every frame by the network.

Long-term usage is always counted. TRAM counts it only for videos of 40 frames or more
(`enable_long_term_count_usage`), but it is read only when dropping prototypes, which takes 7
consolidations (~200 frames at TRAM's settings), so counting it always gives the same results.
All memory arithmetic is float32.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class MemorySettings:
    top_k: int = 30
    long_term: bool = True
    min_mid_term_frames: int = 5
    max_mid_term_frames: int = 10
    num_prototypes: int = 128
    max_long_term_elements: int = 1000


def similarity(mem_key: torch.Tensor, mem_shrinkage: torch.Tensor | None, query_key: torch.Tensor,
               query_selection: torch.Tensor | None) -> torch.Tensor:
    """mem_key (Ck, N), mem_shrinkage (1, N), query_key and query_selection (Ck, M) -> (N, M).
    Without a selection every channel counts alike (and the query's own norm, constant per query, is
    left out)."""
    ck = mem_key.shape[0]
    mk = mem_key.float().T
    qk = query_key.float()
    if query_selection is not None:
        qe = query_selection.float()
        sim = -(mk.pow(2) @ qe) + 2 * (mk @ (qk * qe)) - (qe * qk.pow(2)).sum(0, keepdim=True)
    else:
        sim = -mk.pow(2).sum(1, keepdim=True) + 2 * (mk @ qk)
    if mem_shrinkage is not None:
        sim = sim * mem_shrinkage.float().T
    return sim / math.sqrt(ck)


def topk_softmax(sim: torch.Tensor, top_k: int | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per query (column): softmax over its top-k memory elements, zero elsewhere. Returns the
    affinity (N, M) and each memory element's usage (N,): its summed weight over the queries."""
    if top_k is None or top_k >= sim.shape[0]:
        affinity = torch.softmax(sim, dim=0)
    else:
        values, indices = torch.topk(sim, k=top_k, dim=0)
        weights = torch.softmax(values, dim=0)        # max-subtracted: DEVA's plain exp, without its underflow
        affinity = torch.zeros_like(sim).scatter_(0, indices, weights)
    return affinity, affinity.sum(1)


def readout(affinity: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """values (..., C, N), affinity (N, M) -> (..., C, M)."""
    return values.float() @ affinity


class KeyValueStore:
    """Working or long-term memory: per bucket the keys (Ck, N), shrinkage (1, N), selection (Ck, N,
    working memory only) and usage; per object its values (Cv, N) over its bucket's elements."""

    def __init__(self, keep_selection: bool):
        self.keep_selection = keep_selection
        self.next_bucket = 0                                 # never reused, as DEVA's global bucket id
        self.buckets: dict[int, list[int]] = {}
        self.key: dict[int, torch.Tensor] = {}
        self.shrinkage: dict[int, torch.Tensor] = {}
        self.selection: dict[int, torch.Tensor] = {}
        self.use: dict[int, torch.Tensor] = {}
        self.life: dict[int, torch.Tensor] = {}
        self.value: dict[int, torch.Tensor] = {}

    def size(self, bucket: int) -> int:
        return self.key[bucket].shape[1] if bucket in self.key else 0

    def engaged(self, bucket: int | None = None) -> bool:
        return bool(self.buckets) if bucket is None else bucket in self.buckets

    def add(self, key: torch.Tensor, values: dict[int, torch.Tensor], shrinkage: torch.Tensor,
            selection: torch.Tensor | None, bucket: int | None = None) -> None:
        """Append one frame (or a bucket's prototypes, given `bucket`). Objects already stored extend
        their bucket; the first new object opens a bucket for all the new ones."""
        if bucket is not None:
            touched = {bucket}
            for obj, value in values.items():
                self.value[obj] = torch.cat([self.value[obj], value], 1) if obj in self.value else value
            self.buckets[bucket] = list(values)
        else:
            touched, opened = set(), None
            for obj, value in values.items():
                if obj in self.value:
                    self.value[obj] = torch.cat([self.value[obj], value], 1)
                    touched.add(next(b for b, objs in self.buckets.items() if obj in objs))
                else:
                    self.value[obj] = value
                    if opened is None:
                        opened, self.next_bucket = self.next_bucket, self.next_bucket + 1
                        self.buckets[opened] = []
                    self.buckets[opened].append(obj)
                    touched.add(opened)
        n = key.shape[1]
        fresh = {"key": key, "shrinkage": shrinkage, "use": torch.zeros(n, device=key.device),
                 "life": torch.full((n,), 1e-7, device=key.device)}
        if self.keep_selection:
            fresh["selection"] = selection
        for b in self.buckets:
            if b not in touched:
                continue
            for name, tensor in fresh.items():
                store = getattr(self, name)
                store[b] = torch.cat([store[b], tensor], -1) if b in store else tensor

    def update_usage(self, bucket: int, usage: torch.Tensor) -> None:
        self.use[bucket] += usage
        self.life[bucket] += 1

    def usage(self, bucket: int) -> torch.Tensor:
        return self.use[bucket] / self.life[bucket]

    def sliced(self, bucket: int, start: int, end: int):
        """(key, shrinkage, selection, {object: values}, usage) of elements [start:end] (end 0: to the end)."""
        part = slice(start, end if end != 0 else None)
        selection = self.selection[bucket][:, part] if self.keep_selection else None
        values = {obj: self.value[obj][:, part] for obj in self.buckets[bucket]}
        return (self.key[bucket][:, part], self.shrinkage[bucket][:, part], selection, values,
                self.usage(bucket)[part])

    def _keep(self, bucket: int, keep) -> None:
        for store in (self.key, self.shrinkage, self.use, self.life) + ((self.selection,) if self.keep_selection
                                                                        else ()):
            store[bucket] = store[bucket][..., keep]
        for obj in self.buckets[bucket]:
            self.value[obj] = self.value[obj][:, keep]

    def sieve(self, bucket: int, start: int, end: int, min_size: int) -> None:
        """Drop elements [start:end] (end < 0, or 0: to the end) unless the bucket holds <= min_size."""
        n = self.size(bucket)
        if n <= min_size:
            return
        stop = n + end if end < 0 else n
        keep = torch.cat([torch.arange(start), torch.arange(stop, n)]).to(self.key[bucket].device)
        self._keep(bucket, keep)

    def remove_obsolete(self, bucket: int, max_size: int) -> None:
        """Drop the least used elements (usage / age) down to max_size; ties at the cut go too."""
        usage = self.usage(bucket)
        cut = torch.topk(usage, k=self.size(bucket) - max_size, largest=False, sorted=True).values[-1]
        self._keep(bucket, usage > cut)

    def purge_except(self, keep_objects) -> None:
        keep_objects = set(keep_objects)
        for bucket in list(self.buckets):
            self.buckets[bucket] = [obj for obj in self.buckets[bucket] if obj in keep_objects]
            if not self.buckets[bucket]:
                del self.buckets[bucket]
                for store in (self.key, self.shrinkage, self.use, self.life, self.selection):
                    store.pop(bucket, None)
        self.value = {obj: v for obj, v in self.value.items() if obj in keep_objects}


class MemoryManager:
    """Working, long-term and sensory memory of all objects, keyed by object id."""

    def __init__(self, settings: MemorySettings, sensory_dim: int):
        self.settings = settings
        self.sensory_dim = sensory_dim
        self.work = KeyValueStore(keep_selection=settings.long_term)
        self.long = KeyValueStore(keep_selection=False)
        self.sensory: dict[int, torch.Tensor] = {}
        self.frame_tokens: int | None = None                   # h * w of one memory frame
        self.engaged = False

    def match(self, query_key: torch.Tensor, query_selection: torch.Tensor) -> dict[int, torch.Tensor]:
        """query_key and query_selection (Ck, h, w) -> {object: read-out (Cv, h, w)}."""
        h, w = query_key.shape[-2:]
        qk, qe = query_key.flatten(1), query_selection.flatten(1)
        readouts = {}
        for bucket, objects in self.work.buckets.items():
            long_size = self.long.size(bucket) if self.settings.long_term else 0
            key, shrinkage = self.work.key[bucket], self.work.shrinkage[bucket]
            if long_size:
                key = torch.cat([self.long.key[bucket], key], 1)
                shrinkage = torch.cat([self.long.shrinkage[bucket], shrinkage], 1)
            affinity, usage = topk_softmax(similarity(key, shrinkage, qk, qe), self.settings.top_k)
            if self.settings.long_term:
                self.work.update_usage(bucket, usage[long_size:])
                if long_size:
                    self.long.update_usage(bucket, usage[:long_size])
            values = torch.stack([self.work.value[obj] for obj in objects])
            if long_size:
                values = torch.cat([torch.stack([self.long.value[obj] for obj in objects]), values], -1)
            out = readout(affinity, values).view(len(objects), -1, h, w)
            readouts.update(zip(objects, out))
        return readouts

    def add(self, key: torch.Tensor, shrinkage: torch.Tensor, selection: torch.Tensor, values: torch.Tensor,
            objects: list[int]) -> None:
        """One memory frame: key and selection (Ck, h, w), shrinkage (1, h, w), values (N, Cv, h, w)."""
        self.engaged = True
        if self.frame_tokens is None:
            self.frame_tokens = values.shape[-2] * values.shape[-1]
        selection = selection.flatten(1).float() if self.settings.long_term else None
        self.work.add(key.flatten(1).float(), {obj: values[i].flatten(1).float() for i, obj in enumerate(objects)},
                      shrinkage.flatten(1).float(), selection)
        if not self.settings.long_term:
            return
        s, hw = self.settings, self.frame_tokens
        for bucket in list(self.work.buckets):
            if self.work.size(bucket) >= s.max_mid_term_frames * hw:
                if self.long.size(bucket) >= s.max_long_term_elements - s.num_prototypes:
                    self.long.remove_obsolete(bucket, s.max_long_term_elements - s.num_prototypes)
                self._consolidate(bucket)

    def _consolidate(self, bucket: int) -> None:
        hw, min_tokens = self.frame_tokens, self.settings.min_mid_term_frames * self.frame_tokens
        key, shrinkage, selection, values, usage = self.work.sliced(bucket, hw, -min_tokens + hw)
        chosen = torch.topk(usage, k=self.settings.num_prototypes, sorted=True).indices
        affinity, _ = topk_softmax(similarity(key, shrinkage, key[:, chosen], selection[:, chosen]), None)
        prototypes = {obj: readout(affinity, v) for obj, v in values.items()}
        self.work.sieve(bucket, hw, -min_tokens + hw, min_size=min_tokens + hw)
        self.long.add(key[:, chosen], prototypes, readout(affinity, shrinkage), None, bucket=bucket)

    def purge_except(self, keep_objects: list[int]) -> None:
        self.work.purge_except(keep_objects)
        self.long.purge_except(keep_objects)
        self.sensory = {obj: h for obj, h in self.sensory.items() if obj in keep_objects}
        if not self.work.engaged():
            self.engaged = False

    def get_sensory(self, objects: list[int], like: torch.Tensor) -> torch.Tensor:
        """(1, N, Cv, h, w); objects seen for the first time start from zeros shaped like `like` (.., h, w)."""
        for obj in objects:
            if obj not in self.sensory:
                self.sensory[obj] = torch.zeros(self.sensory_dim, *like.shape[-2:], device=like.device)
        return torch.stack([self.sensory[obj] for obj in objects]).unsqueeze(0)

    def set_sensory(self, sensory: torch.Tensor, objects: list[int]) -> None:
        for i, obj in enumerate(objects):
            self.sensory[obj] = sensory[0, i].float()
