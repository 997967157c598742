# golden_lib.R -- what make_golden.R and make_golden_factors.R share: the packages, the contrasts,
# the versions and golden(), which fits one model and writes golden_<name>.json.

suppressPackageStartupMessages({
  library(lme4); library(lmerTest); library(emmeans); library(pbkrtest)
  library(nlme); library(jsonlite)
})
options(contrasts = c("contr.sum", "contr.poly"))
out_dir <- "tests/data/r_golden"
if (!dir.exists(out_dir)) stop("run from the repository root (Rscript tests/data/r_golden/make_golden*.R)")

versions <- list(
  R = R.version.string,
  lme4 = as.character(packageVersion("lme4")),
  lmerTest = as.character(packageVersion("lmerTest")),
  emmeans = as.character(packageVersion("emmeans")),
  pbkrtest = as.character(packageVersion("pbkrtest")),
  nlme = as.character(packageVersion("nlme")),
  Matrix = as.character(packageVersion("Matrix")),
  numDeriv = as.character(packageVersion("numDeriv")))

## ---- golden values ---------------------------------------------------------
if (!exists("golden_command")) golden_command <- "Rscript tests/data/r_golden/make_golden.R"
as_rows <- function(df) lapply(seq_len(nrow(df)), function(i) as.list(df[i, , drop = FALSE]))

golden <- function(name, data, dv, fixed, subject, factors, specs, pair_specs) {
  d <- data
  for (f in c(factors, subject)) d[[f]] <- factor(d[[f]])
  fml <- as.formula(sprintf("%s ~ %s + (1 | %s)", dv, fixed, subject))
  m <- lmerTest::lmer(fml, data = d, REML = TRUE)
  vc <- as.data.frame(VarCorr(m))
  s <- summary(m)$coefficients     # Satterthwaite t tests
  fe <- data.frame(name = rownames(s), estimate = s[, "Estimate"], se = s[, "Std. Error"],
                   df = s[, "df"], t = s[, "t value"], p = s[, "Pr(>|t|)"])
  anova_tab <- function(ddf) {
    a <- anova(m, type = 3, ddf = ddf)
    data.frame(term = rownames(a), num_df = a$NumDF, den_df = a$DenDF,
               F = a[["F value"]], p = a[["Pr(>F)"]])
  }
  ls_tab <- function(spec, mode) {
    e <- emmeans(m, as.formula(paste("~", spec)), lmer.df = mode)
    x <- as.data.frame(summary(e, level = 0.95))
    names(x)[names(x) == "emmean"] <- "lsmean"
    names(x)[names(x) == "SE"] <- "se"
    names(x)[names(x) == "lower.CL"] <- "lower"
    names(x)[names(x) == "upper.CL"] <- "upper"
    for (f in strsplit(spec, ":")[[1]]) x[[f]] <- as.character(x[[f]])
    x
  }
  pair_tab <- function(spec, mode) {
    e <- emmeans(m, as.formula(paste("~", spec)), lmer.df = mode)
    x <- as.data.frame(summary(pairs(e)))   # emmeans default: Tukey for > 2 means
    data.frame(contrast = as.character(x$contrast), estimate = x$estimate, se = x$SE,
               df = x$df, t = x$t.ratio, p = x$p.value)
  }
  modes <- c(satterthwaite = "satterthwaite", `kenward-roger` = "kenward-roger")
  res <- list(
    name = name, versions = versions,
    command = golden_command,
    r_code = list(
      model = sprintf("lmerTest::lmer(%s ~ %s + (1 | %s), REML = TRUE) with options(contrasts = c('contr.sum', 'contr.poly'))",
                      dv, fixed, subject),
      anova = "anova(m, type = 3, ddf = 'Satterthwaite' | 'Kenward-Roger')",
      lsmeans = "summary(emmeans(m, ~ spec, lmer.df = 'satterthwaite' | 'kenward-roger'))",
      pairs = "summary(pairs(emmeans(m, ~ spec, lmer.df = ...)))  (Tukey adjustment for > 2 means)",
      fixed_effects = "summary(m)$coefficients (Satterthwaite)"),
    dv = dv, fixed = fixed, subject = subject, factors = factors,
    n_obs = nobs(m), n_subjects = as.integer(ngrps(m)[[subject]]),
    theta = unname(getME(m, "theta")), sigma = sigma(m),
    variance_components = list(subject = vc$vcov[vc$grp == subject],
                               residual = vc$vcov[vc$grp == "Residual"]),
    reml_criterion = unname(REMLcrit(m)),
    fixed_effects = as_rows(fe),
    anova = list(satterthwaite = as_rows(anova_tab("Satterthwaite")),
                 `kenward-roger` = as_rows(anova_tab("Kenward-Roger"))),
    lsmeans = lapply(setNames(specs, specs), function(sp)
      lapply(modes, function(md) as_rows(ls_tab(sp, md)))),
    pairs = lapply(setNames(pair_specs, pair_specs), function(sp)
      lapply(modes, function(md) as_rows(pair_tab(sp, md)))))
  write(toJSON(res, auto_unbox = TRUE, digits = NA, pretty = TRUE),
        file.path(out_dir, sprintf("golden_%s.json", name)))
  cat("wrote", name, "\n")
}

