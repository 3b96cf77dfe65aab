# Cluster profile for the Snakemake slurm executor plugin:
#   pip install -e '.[slurm]'
#   snakemake --profile workflow/profiles/slurm            # whole pipeline
#   snakemake --profile workflow/profiles/slurm ablations  # the ablation study
# Per-scan rules become one small job each; training, fitting and extraction (and their ablation
# copies) ask for a GPU (they use CUDA when present, CPU otherwise). Adjust the partition names
# to your cluster.
executor: slurm
jobs: 100
latency-wait: 60
rerun-incomplete: true
keep-going: true
printshellcmds: true
default-resources:
  slurm_partition: "cpu"
  mem_mb: 4000
  runtime: 30
  cpus_per_task: 1
set-resources:
  synth:
    mem_mb: 8000
    runtime: 60
  align:
    mem_mb: 8000
    runtime: 30
  train: &train
    slurm_partition: "gpu"
    gpu: 1
    cpus_per_task: 8
    mem_mb: 64000
    runtime: 2880
  train_ablation: *train
  fit: &fit
    slurm_partition: "gpu"
    gpu: 1
    cpus_per_task: 4
    mem_mb: 16000
    runtime: 60
  fit_ablation: *fit
  extract_fit: &extract
    slurm_partition: "gpu"
    gpu: 1
    cpus_per_task: 4
    mem_mb: 16000
    runtime: 30
  extract_mean: *extract
  extract_ablation: *extract
set-threads:
  train: 8
  train_ablation: 8
  fit: 4
  fit_ablation: 4
  extract_fit: 4
  extract_mean: 4
  extract_ablation: 4
