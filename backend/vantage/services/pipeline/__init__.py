"""The analysis of a session as typed stages, each a function of typed inputs to a typed, frozen output;
no stage reads the database or knows where it runs (a job thread, a worker process):

    detect      images → corners            `vantage.services.analysis.detect_many` (the import's overlap
                                             of detection and per-location solves stays in `import_run`)
    calibrate   per-location solves → the session's camera models under its intrinsics mode
                                            `calibrate.calibrate` (per_location | shared | file)
    measure     a calibrated location → its tracker registration, σ of the detection error and hand-eye
                                            `measure.measure`
    study       a location's bursts → `BurstStudy` (one filter study, mean×N among its candidates)
                                            `study.study`

`analyse.analyse` runs calibrate → measure → study for the locations a use case says to recompute, and
returns one `LocationAnalysis` (`vantage.core.location_analysis`) per location. Import, extension, re-solve
and added calibrations are short orchestrations of it (docs/architecture.md).
"""

from vantage.core.location_analysis import BurstStudy, HandEyeResult, LocationAnalysis
from vantage.services.pipeline.analyse import Analysis, Inputs, analyse
from vantage.services.pipeline.calibrate import calibrate
from vantage.services.pipeline.measure import hand_eye, measure, register
from vantage.services.pipeline.study import study

__all__ = ["Analysis", "BurstStudy", "HandEyeResult", "Inputs", "LocationAnalysis", "analyse", "calibrate",
           "hand_eye", "measure", "register", "study"]
