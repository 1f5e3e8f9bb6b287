"""One registry turns a policy name or path into a policy, for eval, deploy and the demo alike."""

from __future__ import annotations

import pytest

from flipperctl.onboard import ActionMapping, HeightmapSpec, ObservationBuilder
from flipperctl.policies.runtime.baseline import BaselineController
from flipperctl.policies.runtime.exported import SHIPPED, ExportedPolicy, PolicyLoadError, policy_path
from flipperctl.policies.runtime.interface import Policy
from flipperctl.policies.runtime.registry import ObservationSizeError, UnknownPolicyError, names, resolve
from flipperctl.policies.runtime.simple import HoldPolicy, SweepPolicy
from flipperctl.robot import DEFAULT_ROBOT


def test_every_name_resolves_to_a_policy_of_its_kind():
    assert set(names()) == {"baseline", "baseline-belly-push", "hold", "sweep", *SHIPPED}
    kinds = {"baseline": BaselineController, "baseline-belly-push": BaselineController, "hold": HoldPolicy, "sweep": SweepPolicy}
    for name in names():
        policy = resolve(name)
        assert isinstance(policy, Policy)
        assert isinstance(policy, kinds.get(name, ExportedPolicy)), name
    assert resolve("baseline-belly-push").belly_push and not resolve("baseline").belly_push


def test_the_baseline_without_an_environment_reads_the_standard_layout():
    policy = resolve("baseline")
    assert policy.control_hz == 20.0
    assert policy.heightmap_spec == HeightmapSpec()
    assert policy.observation_builder(DEFAULT_ROBOT).describe() == ObservationBuilder(DEFAULT_ROBOT, HeightmapSpec(), 5).describe()
    assert policy.action_mapping(DEFAULT_ROBOT).spec == ActionMapping(DEFAULT_ROBOT).spec


def test_the_baseline_is_built_on_the_environments_layout_and_rate():
    builder, mapping = ObservationBuilder(DEFAULT_ROBOT, HeightmapSpec(), 5), ActionMapping(DEFAULT_ROBOT)
    policy = resolve("baseline-belly-push", builder=builder, mapping=mapping, control_hz=10.0)
    assert policy.builder is builder and policy.mapping is mapping and policy.control_hz == 10.0
    assert resolve("hold", control_hz=10.0).control_hz == 10.0


def test_a_path_loads_the_exported_policy_there():
    name = next(iter(SHIPPED))
    by_path = resolve(str(policy_path(name)))
    assert isinstance(by_path, ExportedPolicy)
    assert by_path.meta == resolve(name).meta


def test_an_unknown_name_is_refused_naming_it_and_every_valid_name():
    with pytest.raises(UnknownPolicyError) as err:
        resolve("shipped-tdd3")
    message = str(err.value)
    assert "'shipped-tdd3'" in message
    assert all(n in message for n in names())
    assert isinstance(err.value, ValueError)  # the command line reports it and exits 2


def test_an_exported_policy_that_does_not_fit_the_environment_is_refused():
    blind = ObservationBuilder(DEFAULT_ROBOT, None, 5)
    with pytest.raises(ObservationSizeError, match="expects .* observations, the environment gives") as err:
        resolve("shipped-td3", builder=blind)
    assert isinstance(err.value, PolicyLoadError) and isinstance(err.value, ValueError)  # the command line reports it and exits 2
