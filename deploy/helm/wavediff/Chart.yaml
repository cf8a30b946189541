apiVersion: v2
name: wavediff
description: >-
  wavediff on Kubernetes: the API behind a Service, one worker Deployment per model (CPU or GPU) scaled on its
  Redis stream's backlog by KEDA (or an HPA on the Prometheus queue depth), and Redis in the cluster or outside.
type: application
version: 0.1.0
appVersion: "0.1.0"
kubeVersion: ">=1.27.0-0"
