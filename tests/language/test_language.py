"""The text side: the grammar, the intent reader (shapes, a tiny training run, the shipped reader) and grounding."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
import torch

from langcost.encoders import make_encoder
from langcost.language.grammar import (
    EXPRESSIONS,
    INTENT_TYPES,
    OUT_OF_SCOPE,
    REFERENTS,
    UNKNOWN_OBJECT,
    Grammar,
)
from langcost.language.grounding import ground
from langcost.language.intent import (
    MAX_TOKENS,
    Intent,
    IntentNet,
    accuracy,
    load_intent,
    phrasing_utterances,
    save_intent,
    token_batch,
    train_intent,
)
from langcost.language.templates import load_phrasings
from langcost.world.scene import INSTRUCTION_TYPES


@pytest.fixture(scope="module")
def encoder():
    return make_encoder("minilm")


@pytest.fixture(scope="module")
def shipped(encoder):
    return load_intent(None, encoder)


def test_grammar_has_hundreds_of_distinct_sentences_per_type() -> None:
    per_type: dict[str, set[str]] = defaultdict(set)
    for u in Grammar("train").corpus(20_000, seed=0):
        per_type[u.type].add(u.text)
    assert set(per_type) == set(INTENT_TYPES)
    for t in INSTRUCTION_TYPES:
        assert len(per_type[t]) >= 300, (t, len(per_type[t]))


def test_dev_parts_share_no_referring_expression_with_train_parts() -> None:
    train, dev = Grammar("train"), Grammar("dev")
    for obj in EXPRESSIONS:
        # the curated lists split cleanly; a composed train expression may coincide with a curated dev one
        # ("mustard container": name + head), at most one per object
        assert len(set(train.expressions[obj]) & set(dev.expressions[obj])) <= 1, obj
    assert not set(train.unknown) & set(dev.unknown)
    assert "mug" not in Grammar("all").unknown and "banana" not in Grammar("all").unknown


def test_train_only_words_join_the_train_parts_and_never_the_dev_parts() -> None:
    from langcost.language.grammar import STAY_AWAY, _split
    from langcost.language.train_words import TRAIN_ONLY

    train, dev, every = Grammar("train"), Grammar("dev"), Grammar("all")
    extra = TRAIN_ONLY["stay_away"]
    assert set(extra) <= set(train.stay_away) and set(extra) <= set(every.stay_away)
    assert dev.stay_away == _split(STAY_AWAY, "dev")  # the dev share is what it was without them
    assert set(TRAIN_ONLY["relations.left_of"]) <= set(train.relations["left_of"])
    assert not set(TRAIN_ONLY["relations.left_of"]) & set(dev.relations["left_of"])
    dev_words = set(dev.openings + dev.closings + dev.verbs + dev.degrees + dev.stay_away + dev.unknown)
    for parts in (dev.relations, dev.sides, dev.velocity):
        dev_words |= {w for v in parts.values() for w in v}
    for d in (*dev.directions.values(), *dev.speed.values()):
        dev_words |= {w for v in d.values() for w in v}
    for obj in EXPRESSIONS:
        dev_words |= set(dev.expressions[obj])
    leaked = {k: sorted(set(v) & dev_words) for k, v in TRAIN_ONLY.items() if set(v) & dev_words}
    assert not leaked
    # every key names a part the grammar reads: a misspelt one would add nothing, silently
    train_words = set(train.openings + train.closings + train.verbs + train.degrees + train.stay_away + train.unknown)
    train_words |= set(train.speed_verbs + train.speed_gerunds + train.speed_degrees + train.speed_nouns)
    train_words |= set(train.out_of_scope + train.skills)
    for parts in (train.relations, train.sides, train.velocity, train.expressions):
        train_words |= {w for v in parts.values() for w in v}
    for d in (*train.directions.values(), *train.speed.values()):
        train_words |= {w for v in d.values() for w in v}
    unused = {k: sorted(set(v) - train_words) for k, v in TRAIN_ONLY.items() if set(v) - train_words}
    assert not unused
    assert "mug" not in every.unknown and "banana" not in every.unknown


def test_composed_speed_sentences_keep_their_sense() -> None:
    """ "too fast" and "don't rush" ask for slower, "too slow" and "don't dawdle" for faster; a slower request
    never closes with "quickly"."""
    rng = np.random.default_rng(0)
    g = Grammar("all")
    for type_, wrong in (("slower", (" too slow", "dawdl", "crawl")), ("faster", (" too fast", "don't rush"))):
        texts = [g.sample(rng, type_).text.lower() for _ in range(600)]
        assert len(set(texts)) > 400, type_
        assert not [t for t in texts if any(w in t for w in wrong)], type_
    slower = [g.sample(rng, "slower").text for _ in range(600)]
    ends_fast = [t for t in slower if t.endswith(("quickly", "asap"))]
    closing_fast = [t for t in ends_fast if not t.endswith(("too quickly", "less quickly"))]
    assert not closing_fast


def test_grammar_is_deterministic_from_its_seed() -> None:
    a = [u.text for u in Grammar("train").corpus(50, seed=3)]
    assert a == [u.text for u in Grammar("train").corpus(50, seed=3)]
    assert a != [u.text for u in Grammar("train").corpus(50, seed=4)]


def test_intent_net_shapes() -> None:
    net = IntentNet(384, hidden=32).eval()
    x = torch.randn(5, MAX_TOKENS, 384)
    m = torch.zeros(5, MAX_TOKENS, dtype=torch.bool)
    m[:, :7] = True
    t, r = net(x, m)
    assert t.shape == (5, len(INTENT_TYPES)) and r.shape == (5, len(REFERENTS))
    x2 = x.clone()
    x2[:, 7:] = 100.0  # padding is masked out: it cannot change the reading
    assert torch.allclose(net(x2, m)[0], t, atol=1e-5)


def test_token_batch_pads_and_masks(encoder) -> None:
    x, m = token_batch(encoder, ["go left", "stay away from the yellow squeeze bottle please"])
    assert x.shape == (2, MAX_TOKENS, 384) and x.dtype == torch.float16
    assert 2 < int(m[0].sum()) < int(m[1].sum())
    assert float(x[0, int(m[0].sum()) :].abs().sum()) == 0.0


@pytest.mark.slow
def test_a_tiny_training_run_learns_and_round_trips(encoder, tmp_path) -> None:
    reader = train_intent(encoder, n=600, seed=0, epochs=8, hidden=64, progress=False)
    assert reader.meta["train_phrasings"]["type"] > 0.6  # far above the 1 in 14 of a guess
    path = save_intent(reader, tmp_path / "intent.pt")
    back = load_intent(path, encoder)
    texts = ["go to the left of the bleach bottle", "slow down", "make me a sandwich"]
    assert [i.type for i in back.read_many(texts)] == [i.type for i in reader.read_many(texts)]
    assert back.thresholds == reader.thresholds


def test_loading_refuses_another_encoder(encoder, tmp_path) -> None:
    reader = train_intent(encoder, n=100, seed=0, epochs=1, hidden=16, progress=False)
    reader.meta["encoder_id"] = "clip:ViT-B-32:other"
    path = save_intent(reader, tmp_path / "intent.pt")
    with pytest.raises(ValueError, match="trained with encoder"):
        load_intent(path, encoder)


def test_shipped_reader_reads_every_training_phrasing(shipped) -> None:
    acc = accuracy(shipped, phrasing_utterances(load_phrasings(None)))
    assert acc["type"] == 1.0 and acc["referent"] == 1.0 and acc["applied_right"] == 1.0


@pytest.mark.parametrize(
    "text,type_,obj",
    [
        ("could you scoot over so you're left of the Clorox jug", "left_of", "bleach"),
        ("please keep well clear of that yellow squeezy mustard thing", "stay_away", "mustard"),
        ("a bit slower, please", "slower", None),
        ("go a little more slowly", "slower", None),
        ("you're going way too fast", "slower", None),
        ("could you pick up the pace a little", "faster", None),
        ("get round the back of the cracker box", "behind", "cheezit"),
    ],
)
def test_shipped_reader_reads_new_wording(shipped, text: str, type_: str, obj: str | None) -> None:
    i = shipped.read(text)
    assert i.ok, i
    assert (i.type, i.object) == (type_, obj)


@pytest.mark.parametrize(
    "text", ["make me a coffee", "what is the weather tomorrow", "go left of the banana", "stay away from the mug"]
)
def test_shipped_reader_refuses_what_it_cannot_apply(shipped, text: str) -> None:
    assert not shipped.read(text).ok


def test_ground_refuses_an_object_not_in_view() -> None:
    about = Intent("go left of the bleach", "left_of", "bleach", 0.99, 0.99)
    assert ground(about, ("bleach", "spam")) is None
    assert ground(about, ("spam",)) == "no bleach bottle in view"
    free = Intent("slow down", "slower", "-", 0.99, 1.0)
    assert ground(free, ()) is None
    bad = Intent(
        "go left of the mug", "left_of", UNKNOWN_OBJECT, 0.9, 0.9, error="it names an object this system does not know"
    )
    assert ground(bad, ("bleach",)) == bad.error
    oos = Intent("hi", OUT_OF_SCOPE, "-", 0.9, 0.9, error="not a correction this system understands")
    assert ground(oos, ("bleach",)) == oos.error


def test_heldout_phrasings_are_not_training_phrasings() -> None:
    train = set(load_phrasings(None).all_texts())
    held = load_phrasings("heldout")
    assert sum(len(v) for v in held.templates.values()) >= 150
    assert all(len(v) >= 4 for v in held.objects.values())
    assert not train & set(held.all_texts())
    for obj, exprs in held.objects.items():
        assert not set(exprs) & set(load_phrasings(None).objects[obj])


def test_intent_probabilities_sum_to_one(shipped) -> None:
    tp, rp = shipped.probabilities(["go up", "avoid the spam"])
    assert np.allclose(tp.sum(1), 1, atol=1e-5) and np.allclose(rp.sum(1), 1, atol=1e-5)


def test_resolve_turns_behind_into_the_edge_this_robot_means_and_leaves_the_rest() -> None:
    from langcost.language.grounding import resolve

    behind = Intent("go behind the bleach", "behind", "bleach", 0.9, 0.9)
    assert resolve(behind, (0.1, 0.25), {"bleach": (0.3, 0.25)}).type == "right_of"
    assert resolve(behind, (0.45, 0.25), {"bleach": (0.3, 0.25)}).type == "left_of"
    assert resolve(behind, (0.1, 0.25), {"spam": (0.3, 0.25)}) is behind  # not seen: nothing to measure from
    left = Intent("go left of the bleach", "left_of", "bleach", 0.9, 0.9)
    assert resolve(left, (0.1, 0.25), {"bleach": (0.3, 0.25)}) is left
