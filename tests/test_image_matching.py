"""The retry's image-matching helpers: the shared per-thread ORB tools."""

from hmbench import threads
from hmbench_estimators.homography import HomographyEstimator
from hmbench_estimators.image_matching import ORB_PARAMS, orb_tools


def test_orb_tools_are_made_once_per_thread_and_settings():
    orb, matcher = orb_tools(ORB_PARAMS)
    assert orb_tools(dict(reversed(list(ORB_PARAMS.items())))) == (orb, matcher)  # the key ignores order
    assert orb.getMaxFeatures() == ORB_PARAMS["nfeatures"]
    baseline = orb_tools(HomographyEstimator.orb_params)
    assert baseline[0] is not orb and baseline[0].getMaxFeatures() == HomographyEstimator.orb_params["nfeatures"]
    other_thread = threads.thread_map(lambda _: orb_tools(ORB_PARAMS)[0], [0, 1], workers=2)
    assert all(o is not orb for o in other_thread)  # OpenCV's objects are not shared between threads
