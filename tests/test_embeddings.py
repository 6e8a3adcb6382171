"""Class embeddings: captions, the spatial word2vecs and their cache, the semantic table, vector files."""

from __future__ import annotations

import gzip
import hashlib
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from ctxnav.context import captions, embeddings
from ctxnav.context.captions import box_gaps, general_caption, observed_captions, scene_captions, train_captions
from ctxnav.context.embeddings import (
    SEMANTIC_MODEL,
    SEMANTIC_TABLE,
    Embedding,
    EmbeddingConfig,
    build_semantic_table,
    class_phrase,
    class_words,
    cosine_table,
    load_embedding,
    neutral_vector,
    spatial_cache_path,
    spatial_key,
    train_spatial,
)
from ctxnav.context.grid import target_similarity
from ctxnav.storage import write_npz
from ctxnav.world.classes import CLASS_INDEX, CLASS_NAMES, CLASSES, ROOM_TYPES, get_class
from ctxnav.world.layout import generate_layout
from ctxnav.world.rooms import Splits
from tests.helpers import record_layouts

# Small enough to train in a fraction of a second; the default settings are trained once below.
TINY = EmbeddingConfig(vector_size=16, epochs=10, train_scenes=1)


@pytest.fixture(scope="module")
def spatial(tmp_path_factory) -> Embedding:
    """The default spatial embedding, trained once (about 5-8 s here)."""
    return load_embedding(EmbeddingConfig(cache_dir=str(tmp_path_factory.mktemp("embeddings"))))


@pytest.fixture(scope="module")
def semantic() -> Embedding:
    return load_embedding(EmbeddingConfig(name="semantic"))


# -- names and the cosine table ------------------------------------------------------------------


def test_class_names_split_into_lower_case_words():
    assert class_words("DishSponge") == ["dish", "sponge"]
    assert class_words("TVStand") == ["tv", "stand"]
    assert class_words("CD") == ["cd"]
    assert class_phrase("HandTowelHolder") == "hand towel holder"


def test_cosine_table_is_clipped_symmetric_float32_with_an_exact_diagonal():
    rng = np.random.default_rng(0)
    vectors = rng.normal(size=(len(CLASS_NAMES), 8)).astype(np.float32)
    vectors[1] = vectors[0] * 3.0  # parallel rows: rounding could push the cosine past 1
    table = cosine_table(vectors)
    assert table.dtype == np.float32 and table.shape == (len(CLASS_NAMES),) * 2
    assert np.all(np.diag(table) == 1.0) and np.all(np.abs(table) <= 1.0)
    assert np.allclose(table, table.T) and table[0, 1] == pytest.approx(1.0)
    unit = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    assert table[2, 3] == pytest.approx(float(unit[2] @ unit[3]), abs=1e-6)


def test_a_zero_vector_is_refused_by_name():
    vectors = np.ones((len(CLASS_NAMES), 4), np.float32)
    vectors[CLASS_INDEX["Mug"]] = 0
    with pytest.raises(ValueError, match="Mug"):
        cosine_table(vectors)


def test_embedding_tables_are_read_only(semantic):
    with pytest.raises(ValueError):
        semantic.cosine[0, 1] = 0.5


# -- config and name errors ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"name": "glove"}, "name"),
        ({"name": "vectors"}, "vectors_path"),
        ({"vectors_path": "words.txt"}, "vectors_path"),
        ({"vector_size": 0}, "vector_size"),
        ({"window": 0}, "window"),
        ({"epochs": 0}, "epochs"),
        ({"negative": 0}, "negative"),
        ({"sample": 1.0}, "sample"),
        ({"near_radius": 0.0}, "near_radius"),
        ({"near_count": 0}, "near_count"),
        ({"train_scenes": 0}, "train_scenes"),
        ({"train_scenes": 21}, "train_scenes"),
    ],
)
def test_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"embedding\\.{field}"):
        EmbeddingConfig(**kwargs)


def test_an_unknown_embedding_name_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="'glove'.*") as err:
        EmbeddingConfig(name="glove")
    assert "spatial, spatial_table, semantic, vectors" in str(err.value)


def test_an_unknown_class_names_itself_and_the_known_ones(semantic):
    with pytest.raises(ValueError, match="'Spaceship'") as err:
        semantic.similarity("Cup", "Spaceship")
    assert "DishSponge" in str(err.value)
    with pytest.raises(ValueError, match="'cup'"):
        semantic.nearest("cup")


# -- captions ------------------------------------------------------------------------------------


def test_each_instance_says_what_it_stands_on_and_which_room_it_is_in():
    layout = generate_layout("kitchen", 0)
    caps = scene_captions(layout, near_radius=1.5, near_count=3)
    assert len(caps) == 2 * len(layout.instances)
    for k, inst in enumerate(layout.instances):
        region, room = caps[2 * k], caps[2 * k + 1]
        assert room == (inst.cls, "in", "kitchen")
        assert region[:2] == (inst.cls, "on")
        if inst.carrier is not None:
            assert region[2] == layout.instances[inst.carrier].cls
        elif inst.z == 0.0:  # read off the layout: standing on the floor (a door too)
            assert region[2] == "floor" and (get_class(inst.cls).on_floor or inst.cls == "Door")
        else:
            assert region[2] == "wall" and get_class(inst.cls).on_wall


def test_near_names_distinct_other_classes_within_the_radius_nearest_first():
    layout = generate_layout("bathroom", 0)
    boxes = np.array([i.aabb for i in layout.instances])
    for k, region in enumerate(scene_captions(layout, near_radius=1.0, near_count=2)[::2]):
        near = list(region[4:]) if len(region) > 3 else []
        assert len(near) <= 2 and len(set(near)) == len(near)
        assert region[0] not in near and region[2] not in near
        gaps = box_gaps(boxes[k], boxes)
        closest = [min(g for j, g in enumerate(gaps) if layout.instances[j].cls == cls) for cls in near]
        assert all(g <= 1.0 for g in closest) and closest == sorted(closest)


def test_box_gaps_are_zero_when_touching_and_euclidean_otherwise():
    a = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    boxes = np.array([[1.0, 0.0, 0.0, 2.0, 1.0, 1.0], [4.0, 5.0, 0.0, 5.0, 6.0, 1.0], [0.0, 0.0, 2.0, 1.0, 1.0, 3.0]])
    assert box_gaps(a, boxes) == pytest.approx([0.0, 5.0, 1.0])


def test_the_general_captions_come_from_the_class_table():
    assert general_caption(get_class("ToiletPaper")) == ("ToiletPaper", "in", "bathroom", "on", "ToiletPaperHanger")
    sponge = ("DishSponge", "in", "kitchen", "on", "CounterTop", "near", "Sink")
    assert general_caption(get_class("DishSponge")) == sponge


def _train_layout_captions(train_scenes: int) -> tuple:
    """The definition of the default corpus: every train scene's captions, nothing else."""
    indices = Splits(train_scenes=train_scenes).indices("train")
    return tuple(c for room in ROOM_TYPES for i in indices for c in scene_captions(generate_layout(room, i), 1.5, 3))


def test_only_train_scenes_are_read(monkeypatch):
    read = record_layouts(monkeypatch, captions)
    corpus = captions.observed_captions.__wrapped__(2, 1.5, 3)
    assert sorted(read) == sorted((room, i) for room in ROOM_TYPES for i in range(2))
    assert corpus == _train_layout_captions(2)
    assert train_captions(2, 1.5, 3, class_table=False) == observed_captions(2, 1.5, 3)
    assert train_captions(2, 1.5, 3, class_table=True) == tuple(general_caption(c) for c in CLASSES) + corpus


def test_the_default_corpus_holds_no_class_table_caption(monkeypatch):
    default, table = train_captions(2, 1.5, 3, class_table=False), train_captions(2, 1.5, 3, class_table=True)
    general = {general_caption(c) for c in CLASSES}
    assert not general & set(default) and general <= set(table)
    # another class table's near lists: the default corpus does not change, spatial_table's does
    rewired = tuple(replace(c, near=("Toilet",)) for c in CLASSES)
    monkeypatch.setattr(captions, "CLASSES", rewired)
    assert train_captions(2, 1.5, 3, class_table=False) == default
    assert train_captions(2, 1.5, 3, class_table=True) != table


def test_the_default_corpus_names_only_what_the_train_scenes_hold():
    corpus = observed_captions(1, 1.5, 3)
    placed = {inst.cls for room in ROOM_TYPES for inst in generate_layout(room, 0).instances}
    words = {w for c in corpus for w in c}
    assert words - placed == {"on", "near", "in", "floor", "wall", *ROOM_TYPES}
    assert {c[0] for c in corpus} == placed < set(CLASS_NAMES)  # one train scene a room misses classes


# -- spatial: training, determinism, similarities ------------------------------------------------


def test_the_default_spatial_embedding_is_300_d_and_sensible(spatial):
    assert spatial.name == "spatial" and spatial.vectors.shape == (len(CLASS_NAMES), 300)
    assert spatial.vectors.dtype == np.float32 and np.all(np.diag(spatial.cosine) == 1.0)
    s = spatial.similarity
    assert s("DishSponge", "Sink") > s("DishSponge", "Bed") + 0.2
    assert s("ToiletPaper", "Toilet") > s("ToiletPaper", "Fridge") + 0.2
    assert s("RemoteControl", "Television") > s("RemoteControl", "Toilet") + 0.2
    assert s("AlarmClock", "Bed") > s("AlarmClock", "Fridge") + 0.2
    assert s("Pillow", "Sofa") > s("Pillow", "Sink") + 0.2
    assert "ToiletPaperHanger" in [name for name, _ in spatial.nearest("ToiletPaper", 3)]


def test_nearest_is_sorted_and_excludes_the_class_itself(spatial):
    near = spatial.nearest("Mug", k=5)
    assert len(near) == 5 and "Mug" not in [n for n, _ in near]
    values = [v for _, v in near]
    assert values == sorted(values, reverse=True)
    others = np.delete(spatial.cosine[CLASS_INDEX["Mug"]], CLASS_INDEX["Mug"])
    assert values[0] == pytest.approx(float(others.max()))
    with pytest.raises(ValueError, match="k must be"):
        spatial.nearest("Mug", k=0)


@pytest.mark.parametrize("name", ["spatial", "spatial_table"])
def test_two_trainings_in_one_process_are_bit_identical(name):
    config = replace(TINY, name=name)
    assert np.array_equal(train_spatial(config), train_spatial(config))
    assert not np.array_equal(train_spatial(config), train_spatial(replace(config, seed=1)))


def test_classes_without_captions_get_the_neutral_vector(caplog):
    missing = sorted(set(CLASS_NAMES) - {c[0] for c in observed_captions(TINY.train_scenes, 1.5, 3)})
    with caplog.at_level("INFO", logger="ctxnav.context.embeddings"):
        vectors = train_spatial(TINY)
    assert f"{len(missing)} classes occur in no train scene" in caplog.text and missing[0] in caplog.text
    for name in CLASS_NAMES:
        neutral = neutral_vector(name, TINY)
        assert np.array_equal(vectors[CLASS_INDEX[name]], neutral) == (name in missing)
        assert neutral.dtype == np.float32 and np.linalg.norm(neutral) == pytest.approx(1.0, abs=1e-6)
    cosine = cosine_table(vectors)  # no zero rows: a table like any other
    target = CLASS_INDEX[missing[0]]
    assert target_similarity(cosine, target)[target] == 1.0
    # class-table captions name every class: spatial_table trains them all
    table = train_spatial(replace(TINY, name="spatial_table"))
    assert not any(np.array_equal(table[CLASS_INDEX[n]], neutral_vector(n, TINY)) for n in missing)


def test_neutral_vectors_depend_on_the_seed_and_the_name_only():
    assert np.array_equal(neutral_vector("Safe", TINY), neutral_vector("Safe", replace(TINY, train_scenes=5)))
    assert not np.array_equal(neutral_vector("Safe", TINY), neutral_vector("Safe", replace(TINY, seed=1)))
    assert not np.array_equal(neutral_vector("Safe", TINY), neutral_vector("Mug", TINY))


def test_in_the_default_embedding_only_safe_lacks_captions_and_relates_to_nothing(spatial):
    assert {c[0] for c in observed_captions(10, 1.5, 3)} == set(CLASS_NAMES) - {"Safe"}
    safe = CLASS_INDEX["Safe"]
    assert np.array_equal(spatial.vectors[safe], neutral_vector("Safe", EmbeddingConfig()))
    others = np.delete(spatial.cosine[safe], safe)
    assert np.abs(others).max() < 0.25 and abs(others.mean()) < 0.05  # noise: sd 1/sqrt(300) = 0.06


def test_trainings_in_separate_processes_are_bit_identical():
    script = (
        "import hashlib; from ctxnav.context.embeddings import EmbeddingConfig, train_spatial; "
        "v = train_spatial(EmbeddingConfig(vector_size=16, epochs=10, train_scenes=1)); "
        "print(hashlib.sha256(v.tobytes()).hexdigest())"
    )
    digests = []
    for hash_seed in ("1", "2"):  # different str-hash salts: captions and gensim must not depend on them
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
        digests.append(done.stdout.strip())
    assert digests[0] == digests[1] == hashlib.sha256(train_spatial(TINY).tobytes()).hexdigest()


# -- spatial: the cache --------------------------------------------------------------------------


@pytest.fixture()
def trainings(monkeypatch) -> list[EmbeddingConfig]:
    """Records every training load_embedding starts."""
    calls: list[EmbeddingConfig] = []
    original = embeddings.train_spatial

    def counting(config):
        calls.append(config)
        return original(config)

    monkeypatch.setattr(embeddings, "train_spatial", counting)
    return calls


def test_the_cache_round_trips_without_retraining(tmp_path, trainings):
    config = replace(TINY, cache_dir=str(tmp_path))
    first = load_embedding(config)
    assert len(trainings) == 1 and spatial_cache_path(config).exists()
    second = load_embedding(config)
    assert len(trainings) == 1 and np.array_equal(first.vectors, second.vectors)
    assert spatial_cache_path(config).parent == tmp_path and list(tmp_path.glob("*.tmp")) == []


def test_the_two_spatial_embeddings_have_their_own_cache_files(tmp_path, trainings, caplog):
    plain = replace(TINY, cache_dir=str(tmp_path))
    table = replace(plain, name="spatial_table")
    assert spatial_cache_path(plain).name.startswith("spatial-")
    assert spatial_cache_path(table).name.startswith("spatial_table-")
    assert spatial_key(plain) != spatial_key(table)
    assert not np.array_equal(load_embedding(plain).vectors, load_embedding(table).vectors)
    assert len(trainings) == 2 and len(list(tmp_path.glob("*.npz"))) == 2
    spatial_cache_path(table).replace(spatial_cache_path(plain))  # the old scheme's vectors under the new name
    again = load_embedding(plain)
    assert "other settings" in caplog.text and len(trainings) == 3
    assert np.array_equal(again.vectors, train_spatial(TINY))


def test_other_settings_train_anew(tmp_path, trainings):
    config = replace(TINY, cache_dir=str(tmp_path))
    load_embedding(config)
    other = replace(config, epochs=11)
    assert spatial_cache_path(other) != spatial_cache_path(config)
    load_embedding(other)
    assert trainings == [config, other]
    assert spatial_cache_path(replace(config, cache_dir=str(tmp_path / "elsewhere"))).name == (
        spatial_cache_path(config).name
    )


def test_a_cache_file_with_another_key_is_refused(tmp_path, trainings, caplog):
    config, other = replace(TINY, cache_dir=str(tmp_path)), replace(TINY, cache_dir=str(tmp_path), seed=3)
    load_embedding(config)
    load_embedding(other)
    spatial_cache_path(other).replace(spatial_cache_path(config))  # right name, wrong contents
    again = load_embedding(config)
    assert "other settings" in caplog.text and len(trainings) == 3
    assert np.array_equal(again.vectors, train_spatial(TINY))
    load_embedding(config)
    assert len(trainings) == 3  # the rewritten file is good


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_a_corrupt_cache_file_is_refused_and_rewritten(tmp_path, trainings, caplog, damage):
    config = replace(TINY, cache_dir=str(tmp_path))
    good = load_embedding(config).vectors
    path = spatial_cache_path(config)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if damage == "truncate" else b"not a zip file" * 10)
    again = load_embedding(config)
    assert "corrupt or truncated" in caplog.text and len(trainings) == 2
    assert np.array_equal(again.vectors, good)
    assert path.read_bytes() == data


# -- semantic: the committed table ---------------------------------------------------------------


def test_the_committed_semantic_table_covers_the_classes(semantic):
    with np.load(SEMANTIC_TABLE, allow_pickle=False) as data:
        assert tuple(data["names"].tolist()) == CLASS_NAMES
        assert data["phrases"].tolist() == [class_phrase(n) for n in CLASS_NAMES]
        assert SEMANTIC_MODEL in bytes(data["key"]).decode()
    assert semantic.vectors.shape == (len(CLASS_NAMES), 384) and semantic.dim == 384
    assert np.all(np.isfinite(semantic.vectors))


def test_the_semantic_table_is_sensible(semantic):
    s = semantic.similarity
    assert s("Cup", "Mug") > s("Cup", "Bed") + 0.2
    assert s("ToiletPaper", "Toilet") > s("ToiletPaper", "Fridge") + 0.2
    assert semantic.nearest("Cup", 1)[0][0] == "Mug"


def test_a_semantic_table_for_other_classes_says_to_rebuild_it(tmp_path, monkeypatch):
    stale = tmp_path / "stale.npz"
    arrays = {"names": np.array(CLASS_NAMES[:-1]), "vectors": np.ones((len(CLASS_NAMES) - 1, 4), np.float32)}
    write_npz(stale, {"model": embeddings.SEMANTIC_MODEL}, arrays)
    monkeypatch.setattr(embeddings, "SEMANTIC_TABLE", stale)
    with pytest.raises(ValueError, match="build_semantic_table"):
        load_embedding(EmbeddingConfig(name="semantic"))


def test_building_the_semantic_table_without_the_extra_says_which_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "sentence_transformers", None)  # as if not installed
    with pytest.raises(ImportError, match=r"ctxnav\[semantic\]"):
        build_semantic_table(tmp_path / "table.npz")
    assert not (tmp_path / "table.npz").exists()


# -- vectors: a user's word2vec or GloVe file ----------------------------------------------------


def _word_vectors(drop: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """A small 6-d vector for every word of every class name, plus a word no class uses."""
    words = sorted({w for n in CLASS_NAMES for w in class_words(n)} | {"unrelated"})
    rng = np.random.default_rng(7)
    return {w: rng.normal(size=6).astype(np.float32) for w in words if w not in drop}


def _write_text(path, vectors: dict[str, np.ndarray], header: bool) -> str:
    lines = [f"{len(vectors)} 6"] if header else []
    lines += [f"{w} " + " ".join(f"{x:.6f}" for x in v) for w, v in vectors.items()]
    text = ("\n".join(lines) + "\n").encode("utf-8")
    path.write_bytes(gzip.compress(text) if path.suffix == ".gz" else text)
    return str(path)


def _expected(vectors: dict[str, np.ndarray], name: str) -> np.ndarray:
    return np.mean([vectors[w] for w in class_words(name) if w in vectors], axis=0)


@pytest.mark.parametrize(
    "file_name, header",
    [("w.txt", True), ("glove.txt", False), ("glove.txt.gz", False)],
    ids=["word2vec", "glove", "gz"],
)
def test_a_text_vectors_file_averages_the_words_of_each_class(tmp_path, file_name, header):
    words = _word_vectors()
    path = _write_text(tmp_path / file_name, words, header)
    emb = load_embedding(EmbeddingConfig(name="vectors", vectors_path=path))
    assert emb.name == "vectors" and emb.vectors.shape == (len(CLASS_NAMES), 6)
    for name in ("DishSponge", "CD", "TVStand", "HandTowelHolder"):
        assert np.allclose(emb.vectors[CLASS_INDEX[name]], _expected(words, name), atol=1e-5)


def test_a_binary_word2vec_file_loads_like_the_text_one(tmp_path):
    from gensim.models import KeyedVectors

    words = _word_vectors()
    kv = KeyedVectors(vector_size=6)
    kv.add_vectors(list(words), np.stack(list(words.values())))
    kv.save_word2vec_format(str(tmp_path / "words.bin"), binary=True)
    binary = load_embedding(EmbeddingConfig(name="vectors", vectors_path=str(tmp_path / "words.bin")))
    text = load_embedding(EmbeddingConfig(name="vectors", vectors_path=_write_text(tmp_path / "w.txt", words, True)))
    assert np.allclose(binary.vectors, text.vectors, atol=1e-5)


def test_classes_without_any_word_are_all_named_in_one_error(tmp_path):
    path = _write_text(tmp_path / "glove.txt", _word_vectors(drop=("dish", "sponge", "cd", "mug")), header=False)
    with pytest.raises(ValueError, match="3 classes") as err:
        load_embedding(EmbeddingConfig(name="vectors", vectors_path=path))
    message = str(err.value)
    assert "DishSponge (dish sponge)" in message and "CD (cd)" in message and "Mug (mug)" in message


def test_a_class_with_some_words_found_averages_those(tmp_path, caplog):
    words = _word_vectors(drop=("sponge",))
    path = _write_text(tmp_path / "glove.txt", words, header=False)
    emb = load_embedding(EmbeddingConfig(name="vectors", vectors_path=path))
    assert np.allclose(emb.vectors[CLASS_INDEX["DishSponge"]], words["dish"], atol=1e-5)
    assert "DishSponge" in caplog.text
