"""The ShapeNetCore source and the rules of sources: both layouts listed, splits from lists or a draw, ShapeNet's
axes mapped per version, a NOCS name served by ShapeNet, a described category, one source a name per library,
and each bad input one line."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import UserError
from datagen.categories import NOCS, CategoryEntry, resolve_categories
from tests.mesh_quirks import write_fake_shapenet


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("ShapeNetCore")
    return root, write_fake_shapenet(root)


def test_both_layouts_are_listed_and_split_by_lists_or_a_seeded_draw(tree):
    from datagen.library import category_files
    from datagen.shapenet import axes, model_files, version

    root, ids = tree
    files = model_files(root, "03797390")
    assert sorted(files) == sorted(ids["03797390"])  # the folder without a model is passed over
    assert {f"v{version(p)}" for p in files.values()} == {"v1", "v2"}
    assert all(f"v{version(p)}" == ids["03797390"][m] for m, p in files.items())
    assert axes("03797390", files[sorted(files)[0]]) == ("+y", "+z") and axes("03797390", files[sorted(files)[1]]) \
        == ("+y", "+x")
    mugs = sorted(ids["03797390"])
    cats = resolve_categories(("bottle", CategoryEntry(name="mug", shapenet=str(root), val=(mugs[3],),
                                                       test=(mugs[0],))))
    split = category_files(cats["mug"])
    assert [p.parent.name if p.name == "model.obj" else p.parent.parent.name for p in split["train"]] == mugs[1:3]
    assert len(split["val"]) == len(split["test"]) == 1
    drawn = category_files(resolve_categories((CategoryEntry(name="mug", shapenet=str(root), val_fraction=0.5),))
                           ["mug"])
    assert len(drawn["val"]) == 2 and len(drawn["train"]) == 2


def test_a_v1_and_a_v2_model_of_one_shape_are_the_same_nocs_instance(tree, tmp_path):
    """The same laptop written in both layouts (v2 in v2's axes) gives the same normalised mesh."""
    from datagen.library import generate_instance
    from tests.mesh_quirks import V1_TO_V2, laptop_mesh

    root = tmp_path / "sn"
    mesh = laptop_mesh(1.2)
    for mid, v2 in (("a1", False), ("b2", True)):
        d = root / "03642806" / mid / ("models" if v2 else "")
        d.mkdir(parents=True)
        m = mesh.copy()
        if v2:
            m.vertices = m.vertices @ V1_TO_V2.T
        (d / ("model_normalized.obj" if v2 else "model.obj")).write_text(m.export(file_type="obj"))
    cats = resolve_categories((CategoryEntry(name="laptop", shapenet=str(root), train=("a1", "b2")),))
    a, b = (generate_instance("laptop", "train", i, 0, cats) for i in (0, 1))
    va = np.concatenate([p.vertices for p in a.shape.parts])
    vb = np.concatenate([p.vertices for p in b.shape.parts])
    assert np.allclose(np.sort(va, axis=0), np.sort(vb, axis=0), atol=1e-6)


def test_nocs_names_keep_their_facts_and_the_six_from_shapenet_are_nocs(tree):
    root, _ = tree
    six = resolve_categories(tuple(CategoryEntry(name=n, shapenet=str(root)) for n in NOCS.names))
    assert six.is_nocs and not six.is_builtin_nocs and six.same_as(NOCS)
    assert six["mug"].hidden_symmetric and six["can"].can_lie and six["mug"].synset_id == "03797390"
    other = resolve_categories((CategoryEntry(name="chair", shapenet=str(root), synset="03001627", symmetry="none",
                                              size=(0.5, 1.2)),))
    assert not other.is_nocs and other["chair"].source == "ShapeNetCore"


def test_bad_shapenet_sources_are_one_line_each(tree, tmp_path):
    from datagen.library_cli import make_meshes

    root, ids = tree
    lib = tmp_path / "lib"

    def make(**kw):
        make_meshes("all", "train", 1, lib, categories=resolve_categories((CategoryEntry(**kw),)), progress=False)

    with pytest.raises(UserError, match=r"ShapeNetCore root not found: .*nowhere"):
        make(name="mug", shapenet=str(tmp_path / "nowhere"))
    with pytest.raises(UserError, match=r"has no synset folder 02876657"):
        make(name="bottle", shapenet=str(root))
    with pytest.raises(UserError, match=r"val lists 0000feed, which is not a model of .*03797390"):
        make(name="mug", shapenet=str(root), val=("0000feed",))
    with pytest.raises(UserError, match=r"is listed twice in train / val / test"):
        make(name="mug", shapenet=str(root), train=(sorted(ids["03797390"])[0],), val=(sorted(ids["03797390"])[0],))
    with pytest.raises(UserError, match=r"\.synset: missing"):
        resolve_categories((CategoryEntry(name="chair", shapenet=str(root), symmetry="none", size=(0.5, 1)),))
    with pytest.raises(UserError, match=r"exactly one of generator: .*meshes: .*shapenet:"):
        resolve_categories((CategoryEntry(name="mug", shapenet=str(root), meshes=str(root)),))
    with pytest.raises(UserError, match=r"\.val: serves a shapenet: entry"):
        resolve_categories((CategoryEntry(name="mug", generator="datagen.shapes.mug", val=("x",)),))
    with pytest.raises(UserError, match=r"max_faces must be >= 100"):
        resolve_categories((CategoryEntry(name="mug", shapenet=str(root), max_faces=10),))
    assert not lib.exists()


def test_a_library_keeps_one_source_a_name(tree, tmp_path):
    from datagen.library_cli import make_meshes

    root, _ = tree
    lib = tmp_path / "lib"
    make_meshes("mug", "train", 1, lib, progress=False)  # the procedural mug
    shapenet = resolve_categories(("bottle", CategoryEntry(name="mug", shapenet=str(root))))
    with pytest.raises(UserError, match=r"mesh library .*lib holds 'mug' instances made by generator; instances "
                                        r"made by ShapeNetCore go into another library"):
        make_meshes("all", "train", 1, lib, categories=shapenet, progress=False)
    assert sorted(p.name for p in (lib / "models" / "train").iterdir()) == ["mug"]
    make_meshes("all", "train", 1, tmp_path / "other", categories=shapenet, progress=False)


def test_a_described_category_serves_records_and_makes_no_instance(tmp_path):
    from datagen.library_cli import make_meshes

    cats = resolve_categories(("mug", CategoryEntry(name="crate", symmetry="4-fold", size=(0.2, 0.3),
                                                    described=True)))
    assert cats["crate"].source == "" and cats["crate"].symmetry.folds == 4
    with pytest.raises(UserError, match=r"category 'crate' has no source of instances"):
        make_meshes("all", "train", 1, tmp_path / "lib", categories=cats, progress=False)
    with pytest.raises(UserError, match=r"exactly one of"):
        resolve_categories((CategoryEntry(name="crate", symmetry="none", size=(0.2, 0.3)),))
    assert not (tmp_path / "lib").exists()


def test_max_faces_comes_from_category_yaml_or_the_entry(tmp_path):
    from tests.category_meshes import write_crate_folder

    folder = write_crate_folder(tmp_path / "crate", max_faces=5000)
    assert resolve_categories((CategoryEntry(meshes=str(folder)),))["crate"].max_faces == 5000
    assert resolve_categories((CategoryEntry(meshes=str(folder), max_faces=300),))["crate"].max_faces == 300
    with pytest.raises(UserError, match=r"category.yaml: key 'max_faces' must be an integer >= 100"):
        resolve_categories((CategoryEntry(meshes=str(write_crate_folder(tmp_path / "c2", max_faces=5))),))
