# Stage rules: filled in by the stage's issue.


def train_targets():
    return []
