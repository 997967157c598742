"""wisar-fusion, stage 3: scoring, the mixed-model ANOVA, LS means, tables and the report."""
