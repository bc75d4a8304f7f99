# TorchRL's TensorboardLogger: event files under <run dir>/<method>-<disturbance>-s<seed>/; view them with
# `tensorboard --logdir <run dir or sweep dir>`. Needs the optional extra: pip install -e ".[tensorboard]"
backend: tensorboard
