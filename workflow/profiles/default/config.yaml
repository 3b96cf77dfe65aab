# Local defaults: `snakemake --profile workflow/profiles/default` (make demo uses its settings).
cores: 2
printshellcmds: true
rerun-incomplete: true
keep-going: true
show-failed-logs: true
