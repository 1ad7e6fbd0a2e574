# Where things live. root_dir is the directory you launch from.
root_dir: ${agpose.cwd:}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
