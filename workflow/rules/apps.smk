# Stage rules for 'apps'.
# LEAD'S NOTE (snakemake --lint rules): do NOT define Python functions in this file. Put
# apps_targets() and any input functions in workflow/rules/common.smk, in the block marked
# "-- apps --" (small str_replace edit; others edit other blocks of that file). Every rule needs
# `log:` and `conda: CONDA_ENV` (lambdas inline are fine).
