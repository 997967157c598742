# make_golden.R -- golden values for tests/test_mixed.py (analysis/mixed.py).
#
# Run from the repository root:
#     Rscript tests/data/r_golden/make_golden.R
# It writes, into tests/data/r_golden/:
#     study_balanced.csv, study_missing.csv   simulated study-shaped data (made here, seeded)
#     ergoStool.csv, sleepstudy.csv           exported from nlme / lme4
#     boundary.csv                            simulated, a singular (zero subject variance) fit
#     golden_<name>.json                      lme4 + lmerTest + emmeans + pbkrtest results
# The Python tests read only these files; the project never needs R.
#
# Made with (Debian bookworm packages r-base-core r-cran-lme4 r-cran-lmertest
# r-cran-emmeans r-cran-pbkrtest r-cran-nlme):
#     R 4.2.2 Patched (2022-11-10 r83330), lme4 1.1.31, lmerTest 3.1.3,
#     emmeans 1.8.4.1, pbkrtest 0.5.2, nlme 3.1.162, Matrix 1.5.3, numDeriv 2016.8.1.1
# (the versions actually used are also stored in every golden_*.json).

source("tests/data/r_golden/golden_lib.R")

## ---- simulated study-shaped data -------------------------------------------
## 32 runs (subjects) x 8 trials; each run sees the 8 videos once, in a random
## order (position 1-8), and each display x task combination twice.
set.seed(20090601)
n_sub <- 32
video_eff <- rnorm(8, 0, 0.35)
video_fp <- rnorm(8, 0, 0.3)
rows <- list()
for (s in 1:n_sub) {
  order <- sample(8)
  cond <- sample(rep(1:4, 2))
  u_conf <- rnorm(1, 0, 0.5)
  u_fp <- rnorm(1, 0, 0.35)
  for (p in 1:8) {
    v <- order[p]
    display <- c("combined", "side_by_side")[1 + (cond[p] - 1) %/% 2]
    task <- c("one_tone", "two_tone")[1 + (cond[p] - 1) %% 2]
    side <- display == "side_by_side"
    two <- task == "two_tone"
    conf <- 1.6 + 0.15 * side + 0.05 * two - 0.2 * side * (!two) +
      video_eff[v] + 0.03 * p + u_conf + rnorm(1, 0, 0.8)
    lam <- exp(0.6 + 0.25 * side + video_fp[v] + u_fp)
    rows[[length(rows) + 1]] <- data.frame(
      run = s, position = p, video = paste0("v", v), display = display,
      task = task, confidence = round(conf, 3), false_positives = rpois(1, lam))
  }
}
balanced <- do.call(rbind, rows)
# a 3-level grouping of position, for a model with a multi-column interaction
balanced$phase <- c("p1_early", "p2_mid", "p3_late")[findInterval(balanced$position, c(1, 4, 7))]
write.csv(balanced, file.path(out_dir, "study_balanced.csv"), row.names = FALSE)
drop <- sort(sample(nrow(balanced), 13))          # 13 of 256 = 5 %
missing <- balanced[-drop, ]
write.csv(missing, file.path(out_dir, "study_missing.csv"), row.names = FALSE)

data("ergoStool", package = "nlme")
ergo <- data.frame(effort = ergoStool$effort, Type = as.character(ergoStool$Type),
                   Subject = as.character(ergoStool$Subject))
write.csv(ergo, file.path(out_dir, "ergoStool.csv"), row.names = FALSE)
data("sleepstudy", package = "lme4")
sleep <- data.frame(Reaction = sleepstudy$Reaction, Days = sleepstudy$Days,
                    Subject = as.character(sleepstudy$Subject))
write.csv(sleep, file.path(out_dir, "sleepstudy.csv"), row.names = FALSE)

study_fixed <- "display * task + video + position"
study_factors <- c("display", "task", "video", "position")
for (dv in c("confidence", "false_positives")) {
  golden(paste0("study_balanced_", dv), balanced, dv, study_fixed, "run", study_factors,
         c("display", "task", "display:task"), c("display", "task", "video"))
  golden(paste0("study_missing_", dv), missing, dv, study_fixed, "run", study_factors,
         c("display", "task", "display:task"), c("display", "task", "video"))
}
golden("study_missing_phase", missing, "confidence", "display * task + video * phase", "run",
       c("display", "task", "video", "phase"), c("display", "display:task", "phase", "video:phase"),
       c("display:task", "phase"))
golden("study_missing_covariate", missing, "confidence", "display * position + task + video", "run",
       c("display", "task", "video"), c("display", "task", "display:task"), c("display", "video"))
golden("ergoStool", ergo, "effort", "Type", "Subject", "Type", "Type", "Type")
golden("sleepstudy", sleep, "Reaction", "Days", "Subject", character(0), character(0), character(0))

## ---- a boundary (singular) fit: no subject variance ------------------------
## 12 subjects x 6 rows, factor A (3 levels) twice per subject, numeric x; the
## first seed from 1 on whose REML estimate of the subject variance is 0.
for (seed in 1:200) {
  set.seed(seed)
  bd <- data.frame(subject = rep(sprintf("s%02d", 1:12), each = 6),
                   A = rep(c("a", "b", "c"), 24), x = round(runif(72, 0, 10), 2))
  bd$y <- round(5 + c(a = 0, b = 0.5, c = 1)[bd$A] + 0.1 * bd$x + rnorm(72), 3)
  m0 <- lmer(y ~ A + x + (1 | subject), data = bd)
  if (isSingular(m0)) break
}
bd$seed <- seed
write.csv(bd, file.path(out_dir, "boundary.csv"), row.names = FALSE)
golden("boundary", bd, "y", "A + x", "subject", "A", "A", "A")

## ---- a singular fit of the study's own model (issue 16) ---------------------
## The detection rate of a study-shaped design (balanced: 32 runs x 8 trials
## as study_balanced.csv, 2 targets per video, no subject effect): the first
## seed from 1 on whose REML subject variance is 0. The LS means' Satterthwaite
## df at this boundary is what emmeans gives through lmerTest (N - p = 238).
for (seed in 1:200) {
  set.seed(seed)
  sg <- balanced[, c("run", "position", "video", "display", "task")]
  p_hit <- c(0.95, 0.9, 0.92, 0.6, 0.7, 0.93, 0.94, 0.9)[as.integer(sub("v", "", sg$video))]
  sg$detection_rate <- (rbinom(nrow(sg), 1, p_hit) + rbinom(nrow(sg), 1, p_hit)) / 2
  m0 <- suppressMessages(lmer(detection_rate ~ display * task + video + position + (1 | run), data = transform(
    sg, run = factor(run), position = factor(position), video = factor(video), display = factor(display),
    task = factor(task))))
  if (isSingular(m0)) break
}
sg$seed <- seed
write.csv(sg, file.path(out_dir, "study_singular.csv"), row.names = FALSE)
golden("study_singular_detection_rate", sg, "detection_rate", study_fixed, "run", study_factors,
       c("display", "task", "display:task"), c("display", "task"))
