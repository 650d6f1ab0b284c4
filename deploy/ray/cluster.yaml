# A fixed-host Ray cluster for the fleet's fine-tune jobs (`ray up deploy/ray/cluster.yaml`).
# Every host needs Python 3.11, `pip install 'cobot-fleet[plant]'` and the shared FLEET_HOME mount
# (README.md beside this file). The service joins with `ray_address = "HEAD_HOST:6379"`.
cluster_name: cobot-fleet-finetune
provider:
  type: local
  head_ip: HEAD_HOST              # e.g. 10.0.10.20
  worker_ips: [WORKER_HOST_1, WORKER_HOST_2]
auth:
  ssh_user: fleet
  # ssh_private_key: ~/.ssh/id_ed25519
min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 0
head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --num-cpus=2 --include-dashboard=false --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379 --num-cpus=2
