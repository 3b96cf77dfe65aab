# Stage rules: filled in by the stage's issue.


def apps_targets():
    return []
