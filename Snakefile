# The workflow lives in workflow/Snakefile. A plain `include:` would drop its default target
# (`rule all`: Snakemake resets the default target after an include), so include it keeping it.
workflow.include("workflow/Snakefile", overwrite_default_target=True)
