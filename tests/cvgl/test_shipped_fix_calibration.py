"""The packaged fix calibration belongs to the packaged model: the CVGL source uses it by default.

The calibration file records the fingerprint of the model whose margins it was fitted on; a fix
source refuses (and silently falls back from) one fitted on another model. A change to the model's
configuration schema that moved the shipped model's fingerprint would leave every flight on the
margin-only calibration (3.8 % of wrong fixes passed instead of 1.7 %, docs/cvgl_fixes.md)."""

from mgs2net.calibration import load_confidence_calibration
from mgs2net.index import model_fingerprint
from mgs2net.shipped import load_shipped_model
from navfuse.fixsources.cvgl import PACKAGED_FIX_CALIBRATION, CvglSourceConfig, resolve_calibration


def test_shipped_model_resolves_to_its_packaged_registration_aware_calibration():
    model = load_shipped_model().model
    fingerprint = model_fingerprint(model)
    packaged = load_confidence_calibration(PACKAGED_FIX_CALIBRATION)
    assert packaged.model_hash == fingerprint
    margin, with_registration, localizer = resolve_calibration(CvglSourceConfig(), fingerprint, None)
    assert with_registration is not None and margin is not None
    assert localizer.confidence_margin == packaged.margin


def test_fingerprint_does_not_move_when_the_configuration_gains_a_field_at_its_default():
    import copy

    from pydantic import create_model

    model = load_shipped_model().model
    before = model_fingerprint(model)
    Config = type(model.config)
    Extended = create_model("Extended", __base__=Config, future_option=(bool, False))
    extended = copy.copy(model)
    extended.config = Extended(**model.config.model_dump())
    assert model_fingerprint(extended) == before
    changed = copy.copy(model)
    changed.config = Extended(**model.config.model_dump(), future_option=True)
    assert model_fingerprint(changed) != before  # a field that is set still counts
