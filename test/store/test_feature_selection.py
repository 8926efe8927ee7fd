"""The selection draws every top-level feature that makes sense (bridges, tunnels, roads as
their traffic areas, vegetation, city furniture, generic objects) as it draws building hulls,
and takes an LOD choice (default: each object's highest), reporting the LODs drawn."""

from __future__ import annotations

from pathlib import Path

import pytest

from cityar_import.importer import import_files
from cityar_store.city_store import open_store
from cityar_store.errors import StoreError

SAMPLE = Path(__file__).resolve().parents[2] / "data" / "citygml" / "all_feature_classes_v2.gml"
INTERIOR = {"BridgeRoom", "BridgeFurniture", "IntBridgeInstallation", "HollowSpace"}


@pytest.fixture(scope="module")
def features_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    db = tmp_path_factory.mktemp("features") / "features.sqlite"
    import_files([SAMPLE], db, progress=False)
    return db


def _drawn_classes(scene) -> set[str]:
    return {scene.object_classes[i] for b in scene.batches for i in set(b.triangle_object_index)}


def test_outside_draws_the_features_near_at_their_highest_lod(features_db: Path) -> None:
    with open_store(features_db) as store:
        # Beside the bridge's pillar, on the ground: bridge, roads, bench, kiosk within 30 m.
        scene = store.select((20.0, 3.0, 0.0), radius_m=30.0, in_map_frame=True)
    assert scene.case == "outside"
    assert {"BR_1", "RD_1", "CF_1", "GEN_1", "GEN_SIGN"} <= set(scene.features_in_radius)
    drawn = _drawn_classes(scene)
    # The bridge's LOD3 surfaces and door, not its LOD1 solid; the road's LOD2 traffic areas,
    # not its LOD1 surface; no interior, no water body or land use (none near, nor drawn).
    assert {"RoofSurface", "WallSurface", "Door", "BridgeConstructionElement"} <= drawn
    assert {"TrafficArea", "AuxiliaryTrafficArea", "CityFurniture", "GenericCityObject"} <= drawn
    assert not drawn & ({"Bridge", "Road", "WaterBody", "LandUse"} | INTERIOR)
    # LOD 1: the railway and the group's sign have nothing higher.
    assert scene.max_lod is None and scene.lod_range == (1, 3)
    batch_ids = {b.material_id for b in scene.batches}
    assert {"default:TrafficArea", "default:BridgeConstructionElement"} <= batch_ids


def test_lod_choice_draws_each_object_at_its_highest_lod_up_to_it(features_db: Path) -> None:
    with open_store(features_db) as store:
        lod1 = store.select((20.0, 3.0, 0.0), radius_m=30.0, in_map_frame=True, max_lod=1)
        lod2 = store.select((20.0, 3.0, 0.0), radius_m=30.0, in_map_frame=True, max_lod=2)
        lod0 = store.select((20.0, 3.0, 0.0), radius_m=30.0, in_map_frame=True, max_lod=0)
    assert _drawn_classes(lod1) == {"Bridge", "Road", "Railway", "GenericCityObject"}
    assert lod1.lod_range == (1, 1) and lod1.max_lod == 1
    # At LOD 2 the bridge falls back to its LOD2 pillar (BridgePart) and LOD1 solid is gone
    # for the parts that have LOD2; the road shows its traffic areas.
    assert {"TrafficArea", "BridgePart", "CityFurniture"} <= _drawn_classes(lod2)
    assert "Door" not in _drawn_classes(lod2) and lod2.lod_range == (1, 2)
    assert lod0.triangle_count == 0 and lod0.lod_range is None
    with open_store(features_db) as store, pytest.raises(StoreError, match="LOD -1"):
        store.select((20.0, 3.0, 0.0), radius_m=30.0, in_map_frame=True, max_lod=-1)


def test_a_tunnel_and_a_tree_alone(features_db: Path) -> None:
    with open_store(features_db) as store:
        tunnel = store.select((70.0, 3.0, 0.0), radius_m=5.0, in_map_frame=True)
        tree = store.select((50.0, 20.0, 0.0), radius_m=2.0, in_map_frame=True)
    assert tunnel.features_in_radius == ["TU_1"]
    assert _drawn_classes(tunnel) == {
        "GroundSurface",
        "OuterCeilingSurface",
        "TunnelInstallation",
        "TunnelPart",
    }  # the whole tunnel, its part at LOD 1
    assert tree.features_in_radius == ["TREE_1"]
    assert _drawn_classes(tree) == {"SolitaryVegetationObject"} and tree.triangle_count == 12


class _Log:
    def error(self, text: str) -> None:
        raise AssertionError(text)


def test_store_service_lod_parameter_is_applied_and_reported(features_db: Path) -> None:
    from cityar_msgs.srv import SelectScene
    from cityar_store.store_node import StoreService

    answers = {}
    for lod in (None, 1):
        service = StoreService(str(features_db), 1.6, 100.0, _Log(), max_lod=lod)
        request = SelectScene.Request()
        request.position.x, request.position.y, request.position.z = 20.0, 3.0, 0.0
        request.in_map_frame, request.radius_m = True, 30.0
        try:
            answers[lod] = service.select_scene(request, SelectScene.Response())
        finally:
            service.close()
    assert answers[None].success and answers[None].message.endswith("LOD highest, drawn 1..3")
    assert answers[1].success and answers[1].message.endswith("LOD <= 1, drawn 1")
    assert "Bridge" in answers[1].object_classes
    with pytest.raises(StoreError, match="parameter 'lod' is 7"):
        StoreService(str(features_db), 1.6, 100.0, _Log(), max_lod=7)
