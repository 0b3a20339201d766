"""Validates Kubernetes manifests against the API's own JSON schemas (the kubernetes-validate
package ships them for every release), strictly: unknown fields are errors. Prints each
resource as one JSON line (kind, name, and the resource) for the test to check its meaning.

    python k8s_check.py KUBERNETES_VERSION FILE.yaml...
"""

import json
import sys

import kubernetes_validate
import yaml


def main():
    version, files = sys.argv[1], sys.argv[2:]
    failed = False
    for path in files:
        with open(path) as f:
            for resource in yaml.safe_load_all(f):
                if resource is None:
                    continue
                try:
                    kubernetes_validate.validate(resource, version, strict=True)
                except kubernetes_validate.ValidationError as error:
                    print(f"{path}: {error.message} at {'.'.join(str(p) for p in error.path)}", file=sys.stderr)
                    failed = True
                    continue
                print(json.dumps({"file": path, "kind": resource["kind"], "name": resource["metadata"]["name"],
                                  "resource": resource}))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
