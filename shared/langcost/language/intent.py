"""What a correction asks for, read from its words: the intent type and the object it names.

A small network over the frozen encoder's token embeddings (attention pooling:
it learns to look at the one word, "left" or "slower", that a mean-pooled
sentence embedding washes out) predicts the instruction
type (one of the 13, or ``none`` for a text that is not a correction) and the
referent (one of the four objects, no object, or an object the system does
not know). It is trained on the generative grammar (``grammar.py``), tens of
thousands of distinct sentences, so it carries to wording the cost network
never saw. The cost network is then conditioned on the embedding of the
intent's canonical phrasing: C and M still come from the learned network
over the image and the robot's state, and the language side no longer
depends on the 52 templates the network was trained with.

The intent also says when to refuse: a text whose type is ``none``, or whose
type or referent the network is unsure of, is not turned into a map; a
correction about an object is applied only where perception sees it
(``grounding.py``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from langcost.encoders import CachedEncoder
from langcost.instructions import OBJECT_TYPES
from langcost.language.grammar import (
    INTENT_TYPES,
    NO_OBJECT,
    OUT_OF_SCOPE,
    REFERENTS,
    UNKNOWN_OBJECT,
    Grammar,
)
from langcost.language.templates import Phrasings, load_phrasings

FORMAT = "langcost-intent/1"


def default_intent_path() -> Path:
    """The intent reader shipped with the package."""
    return Path(str(resources.files("langcost").joinpath("weights/intent.pt")))


MAX_TOKENS = 40  # longer texts are read from their first 40 word pieces


class IntentNet(nn.Module):
    """Token embeddings (B, T, D) and their mask (B, T) -> type logits (INTENT_TYPES), referent logits (REFERENTS)."""

    def __init__(self, token_dim: int, hidden: int = 256, heads: int = 4, dropout: float = 0.1) -> None:
        super().__init__()
        self.token_dim, self.hidden, self.heads = token_dim, hidden, heads
        self.proj = nn.Sequential(nn.Linear(token_dim, hidden), nn.GELU())
        self.attention = nn.Linear(hidden, heads)
        self.trunk = nn.Sequential(nn.Linear(hidden * heads, hidden), nn.GELU(), nn.Dropout(dropout))
        self.type_head = nn.Linear(hidden, len(INTENT_TYPES))
        self.referent_head = nn.Linear(hidden, len(REFERENTS))

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.proj(tokens.float())
        weights = self.attention(h).masked_fill(~mask[..., None], -1e4).softmax(1)  # (B, T, heads)
        pooled = torch.einsum("bth,btd->bhd", weights, h).flatten(1)
        z = self.trunk(pooled)
        return self.type_head(z), self.referent_head(z)


def token_batch(
    encoder: CachedEncoder, texts: list[str], chunk: int = 512, progress: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Texts -> padded token embeddings (N, MAX_TOKENS, D) in float16 and their mask (N, MAX_TOKENS)."""
    from tqdm import tqdm

    toks: list[np.ndarray] = []
    for i in tqdm(range(0, len(texts), chunk), desc="token embeddings", disable=not progress):
        toks += encoder.encode_tokens(texts[i : i + chunk])
    dim = toks[0].shape[1] if toks else encoder.text_dim
    x = np.zeros((len(texts), MAX_TOKENS, dim), np.float16)
    m = np.zeros((len(texts), MAX_TOKENS), bool)
    for i, t in enumerate(toks):
        t = t[:MAX_TOKENS]
        x[i, : len(t)] = t
        m[i, : len(t)] = True
    return torch.from_numpy(x), torch.from_numpy(m)


@dataclass(frozen=True)
class Intent:
    """One text's reading; ``error`` is set when the text is refused before any env is looked at."""

    text: str
    type: str
    referent: str
    type_p: float
    referent_p: float
    error: str | None = None
    # (type, object) the reader would apply were it sure: set only on a refusal for low confidence
    proposal: tuple[str, str] | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def unsure(self) -> bool:
        """Refused only for low confidence, with a reading worth asking back about."""
        return self.error is not None and self.proposal is not None

    def proposed(self) -> Intent:
        """The proposal as a reading to apply (what a "yes" to "did you mean ...?" applies)."""
        if self.proposal is None:
            raise ValueError(f"{self.text!r}: no reading to propose ({self.error})")
        t, r = self.proposal
        return Intent(self.text, t, r, self.type_p, self.referent_p)

    @property
    def object(self) -> str | None:
        """The known object the correction is about, or None."""
        return self.referent if self.referent not in (NO_OBJECT, UNKNOWN_OBJECT) else None


@dataclass(frozen=True)
class IntentThresholds:
    """Below these probabilities a reading is refused rather than guessed (chosen on the grammar's dev split)."""

    type_p: float = 0.5
    referent_p: float = 0.5
    # a refusal for low confidence asks back ("did you mean ...?") when the best reading is at least this sure
    ask_p: float = 0.2


def refusal(intent_type: str, referent: str, type_p: float, referent_p: float, th: IntentThresholds) -> str | None:
    """Why a reading is not applied anywhere, or None when it may be grounded per env."""
    if intent_type == OUT_OF_SCOPE:
        return "not a correction this system understands"
    if type_p < th.type_p:
        return f"not sure what this asks for (best reading {intent_type!r} at {type_p:.0%})"
    if intent_type in OBJECT_TYPES:
        if referent == UNKNOWN_OBJECT:
            return "it names an object this system does not know"
        if referent == NO_OBJECT or referent_p < th.referent_p:
            return "not sure which object it names"
    return None


KNOWN_OBJECTS = tuple(r for r in REFERENTS if r not in (NO_OBJECT, UNKNOWN_OBJECT))


def proposal(
    intent_type: str, type_p: float, referent_probs: np.ndarray, th: IntentThresholds
) -> tuple[str, str] | None:
    """The reading to ask back about when a text is refused for low confidence, or None to refuse outright.

    Never for a text read as not a correction or as naming an object the system does not know (the likelier
    referent): those are refused as they are. For a type about an object, the proposal names the likeliest
    known object, and only where it is at least ``ask_p`` sure.
    """
    if intent_type == OUT_OF_SCOPE or type_p < th.ask_p:
        return None
    if intent_type not in OBJECT_TYPES:
        return (intent_type, NO_OBJECT)
    known = {r: float(referent_probs[REFERENTS.index(r)]) for r in KNOWN_OBJECTS}
    best = max(known, key=known.__getitem__)
    if known[best] < th.ask_p or float(referent_probs[REFERENTS.index(UNKNOWN_OBJECT)]) >= known[best]:
        return None
    return (intent_type, best)


@dataclass
class IntentReader:
    """The trained intent network with its encoder; ``read`` is what inference calls."""

    net: IntentNet
    encoder: CachedEncoder
    canonical: Phrasings
    thresholds: IntentThresholds = field(default_factory=IntentThresholds)
    meta: dict[str, Any] = field(default_factory=dict)

    @torch.no_grad()
    def probabilities(self, texts: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """(type probabilities (N, len(INTENT_TYPES)), referent probabilities (N, len(REFERENTS)))."""
        if not texts:
            return np.zeros((0, len(INTENT_TYPES)), np.float32), np.zeros((0, len(REFERENTS)), np.float32)
        x, m = token_batch(self.encoder, texts)
        self.net.eval()
        tl, rl = self.net(x, m)
        return tl.softmax(-1).numpy(), rl.softmax(-1).numpy()

    def readings(self, texts: list[str], tp: np.ndarray, rp: np.ndarray) -> list[Intent]:
        """Intents from probabilities, refused where the thresholds say."""
        out = []
        for text, tpi, rpi in zip(texts, tp, rp, strict=True):
            ti, ri = int(tpi.argmax()), int(rpi.argmax())
            t, r = INTENT_TYPES[ti], REFERENTS[ri]
            if t not in OBJECT_TYPES and t != OUT_OF_SCOPE:
                r, rprob = NO_OBJECT, 1.0
            else:
                rprob = float(rpi[ri])
            why = refusal(t, r, float(tpi[ti]), rprob, self.thresholds)
            ask = None
            if why is not None and why.startswith("not sure"):
                ask = proposal(t, float(tpi[ti]), rpi, self.thresholds)
            out.append(Intent(text, t, r, float(tpi[ti]), rprob, why, ask))
        return out

    def read_many(self, texts: list[str]) -> list[Intent]:
        return self.readings(texts, *self.probabilities(texts))

    def read(self, text: str) -> Intent:
        return self.read_many([text])[0]

    def canonical_text(self, intent: Intent) -> str:
        """The training phrasing the cost network is conditioned on for this intent."""
        template = self.canonical.templates[intent.type][0]
        if "{object}" in template:
            if intent.object is None:
                raise ValueError(f"intent {intent.type!r} needs an object")
            return template.format(object=self.canonical.objects[intent.object][0])
        return template


# ---------------------------------------------------------------------------
# training, saving, loading
# ---------------------------------------------------------------------------


def _labels(utts: list) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.array([INTENT_TYPES.index(u.type) for u in utts], np.int64),
        np.array([REFERENTS.index(u.referent) for u in utts], np.int64),
    )


def phrasing_utterances(ph: Phrasings) -> list:
    """Every text of a phrasings file with its labels (for evaluation)."""
    from langcost.language.grammar import Utterance

    out = []
    for t, templates in ph.templates.items():
        for tpl in templates:
            if "{object}" in tpl:
                out += [Utterance(tpl.format(object=e), t, o) for o, exprs in ph.objects.items() for e in exprs]
            else:
                out.append(Utterance(tpl, t, NO_OBJECT))
    return out


def accuracy(reader: IntentReader, utts: list, probs: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, float]:
    """Share of texts read right: type, referent (where it matters), applied right (in-scope texts applied with
    the right reading) and refused right (out-of-scope and unknown-object texts refused)."""
    texts = [u.text for u in utts]
    got = reader.readings(texts, *(probs if probs is not None else reader.probabilities(texts)))
    n = max(1, len(utts))
    type_ok = [g.type == u.type for g, u in zip(got, utts, strict=True)]
    ref_ok = [g.referent == u.referent or u.type not in OBJECT_TYPES for g, u in zip(got, utts, strict=True)]
    should = [u.type != OUT_OF_SCOPE and u.referent != UNKNOWN_OBJECT for u in utts]
    right = [g.ok and s and t and r for g, s, t, r in zip(got, should, type_ok, ref_ok, strict=True)]
    refused_right = [not g.ok and not s for g, s in zip(got, should, strict=True)]
    n_should = max(1, sum(should))
    n_not = max(1, len(utts) - sum(should))
    by_type: dict[str, list[bool]] = {}
    for u, ok, s, refused_ok in zip(utts, right, should, refused_right, strict=True):
        by_type.setdefault(u.type if s else "refuse", []).append(ok if s else refused_ok)
    return {
        "texts": len(utts),
        "type": sum(type_ok) / n,
        "referent": sum(ref_ok) / n,
        "applied_right": sum(right) / n_should,
        "refused_right": sum(refused_right) / n_not,
        # per type: in-scope texts applied with the right reading; "refuse": texts that must be refused, refused
        "by_type": {t: sum(v) / len(v) for t, v in sorted(by_type.items())},
    }


THRESHOLD_GRID = (0.3, 0.4, 0.5, 0.6, 0.7)


def choose_thresholds(reader: IntentReader, dev: list, min_refused: float = 0.95) -> IntentThresholds:
    """The thresholds that apply the most in-scope dev texts right while refusing at least ``min_refused`` of the
    dev texts that must be refused (the lowest thresholds meeting it when none does, the highest)."""
    probs = reader.probabilities([u.text for u in dev])
    rows = []
    for tp in THRESHOLD_GRID:
        for rp in THRESHOLD_GRID:
            reader.thresholds = IntentThresholds(tp, rp)
            a = accuracy(reader, dev, probs)
            rows.append((a["refused_right"] >= min_refused, a["applied_right"], a["refused_right"], reader.thresholds))
    meeting = [r for r in rows if r[0]]
    best = max(meeting, key=lambda r: (r[1], r[2]))[3] if meeting else max(rows, key=lambda r: (r[2], r[1]))[3]
    reader.thresholds = best
    return best


def fit_intent_net(
    x: torch.Tensor,
    mask: torch.Tensor,
    utts: list,
    epochs: int = 20,
    lr: float = 2e-3,
    hidden: int = 256,
    seed: int = 0,
    progress: bool = True,
) -> IntentNet:
    """Fit one intent network on token embeddings ``x`` (N, T, D) with ``mask`` and the labels of ``utts``."""
    from tqdm import tqdm

    torch.manual_seed(seed)
    yt, yr = (torch.from_numpy(a) for a in _labels(utts))
    net = IntentNet(int(x.shape[2]), hidden)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    # the referent only matters (and is only learned) where the type names an object or is out of scope
    ref_weight = torch.tensor([1.0 if INTENT_TYPES[int(t)] in OBJECT_TYPES else 0.2 for t in yt])
    loss_fn = nn.CrossEntropyLoss(reduction="none", label_smoothing=0.05)
    bs = 256
    for _ in tqdm(range(epochs), desc="intent", disable=not progress):
        net.train()
        perm = torch.randperm(len(x))
        for i in range(0, len(x), bs):
            b = perm[i : i + bs]
            xb = x[b].float()
            xb = xb + 0.02 * torch.randn_like(xb)  # a little noise: new wording lands near, not on, the old
            lt, lr_ = net(xb, mask[b])
            loss = loss_fn(lt, yt[b]).mean() + (loss_fn(lr_, yr[b]) * ref_weight[b]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
    net.eval()
    return net


def train_intent(
    encoder: CachedEncoder,
    n: int = 30_000,
    seed: int = 0,
    epochs: int = 20,
    lr: float = 2e-3,
    hidden: int = 256,
    parts: str = "train",
    thresholds: IntentThresholds | None = None,
    progress: bool = True,
) -> IntentReader:
    """Train on ``n`` grammar sentences from ``parts`` (train, or all for a final reader) and the cost network's
    own phrasings; thresholds are chosen on the dev parts unless given. Dev figures are held out only with
    ``parts="train"``."""
    t0 = time.time()
    train, dev = intent_corpora(n, seed, parts)
    x, mask = token_batch(encoder, [u.text for u in train], progress=progress)
    net = fit_intent_net(x, mask, train, epochs, lr, hidden, seed, progress)
    reader = IntentReader(net, encoder, load_phrasings(None))
    if thresholds is None:
        choose_thresholds(reader, dev)
    else:
        reader.thresholds = thresholds
    meta = {
        "parts": parts,
        "thresholds": dataclasses.asdict(reader.thresholds),
        "encoder_id": encoder.id,
        "train_sentences": len(train),
        "train_distinct": len({u.text for u in train}),
        "seed": seed,
        "epochs": epochs,
        "hidden": hidden,
        "minutes": (time.time() - t0) / 60,
        "dev": accuracy(reader, dev),
        "train_phrasings": accuracy(reader, phrasing_utterances(load_phrasings(None))),
    }
    reader.meta = meta
    return reader


def intent_corpora(n: int, seed: int, parts: str) -> tuple[list, list]:
    """(training sentences from ``parts`` plus the cost network's own phrasings, dev sentences)."""
    train = Grammar(parts).corpus(n, seed)
    dev = Grammar("dev").corpus(max(2000, n // 5), seed + 1)
    train += phrasing_utterances(load_phrasings(None)) * 3  # the cost network's own phrasings must read right
    return train, dev


def save_intent(reader: IntentReader, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.half() for k, v in reader.net.state_dict().items()}
    blob = {
        "format": FORMAT,
        "state_dict": state,
        "token_dim": reader.net.token_dim,
        "hidden": reader.net.hidden,
        "thresholds": {"type_p": reader.thresholds.type_p, "referent_p": reader.thresholds.referent_p},
        "types": list(INTENT_TYPES),
        "referents": list(REFERENTS),
        "meta": reader.meta,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def load_intent(path: str | Path | None, encoder: CachedEncoder) -> IntentReader:
    """Load an intent reader (default: the shipped one) for ``encoder``, which must be the one it was trained on."""
    path = Path(path) if path else default_intent_path()
    if not path.exists():
        raise FileNotFoundError(f"intent reader {path} does not exist (train one with `langcost train-intent`)")
    blob = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a langcost intent reader")
    if tuple(blob["types"]) != INTENT_TYPES or tuple(blob["referents"]) != REFERENTS:
        raise ValueError(f"{path}: trained for other types or referents than this version knows")
    want = blob["meta"].get("encoder_id")
    if want and want != encoder.id:
        raise ValueError(f"{path}: trained with encoder {want!r}, got {encoder.id!r}")
    net = IntentNet(int(blob["token_dim"]), int(blob["hidden"]))
    net.load_state_dict({k: v.float() for k, v in blob["state_dict"].items()})
    net.eval()
    return IntentReader(net, encoder, load_phrasings(None), IntentThresholds(**blob["thresholds"]), blob["meta"])
