# make_golden_factors.R -- golden values of a study with an extra factor (issue 23, [[factors]]):
# tests/test_mixed.py's case study_opacity_* (analysis/mixed.py on display * task * opacity).
#
# Run from the repository root:
#     Rscript tests/data/r_golden/make_golden_factors.R
# It reads study_opacity.csv (128 trials of 16 simulated participants of the protocol
# tests/data/protocols/opacity.toml: side-by-side / combined x two / one tone x faint / strong
# overlay, 8 videos, two Williams blocks; the trials.csv of `wisar analyze`, columns cut) and
# writes golden_study_opacity_<response>.json. The Python tests read only these files.
golden_command <- "Rscript tests/data/r_golden/make_golden_factors.R"
source("tests/data/r_golden/golden_lib.R")

opacity <- read.csv(file.path(out_dir, "study_opacity.csv"))
fixed <- "display * task * opacity + video + position"
factors <- c("display", "task", "opacity", "video", "position")
for (dv in c("false_positives", "miscounted_tones")) {
  golden(paste0("study_opacity_", dv), opacity, dv, fixed, "run", factors,
         c("display", "task", "opacity", "display:opacity", "display:task:opacity"),
         c("display", "opacity"))
}
