{{- $root := . -}}
{{- $mode := include "wavediff.autoscalingMode" . -}}
{{- $fullname := include "wavediff.fullname" . -}}
{{- $auth := include "wavediff.redisAuth" . -}}
{{- if and (eq $mode "keda") (or $auth .Values.redis.tls.caSecret) }}
---
# What KEDA's redis-streams scaler needs to get into Redis: the password and the CA, from their Secrets.
apiVersion: keda.sh/v1alpha1
kind: TriggerAuthentication
metadata:
  name: {{ $fullname }}-redis
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
spec:
  secretTargetRef:
    {{- if $auth }}
    - parameter: password
      name: {{ include "wavediff.redisSecretName" . }}
      key: {{ .Values.redis.auth.passwordKey }}
    {{- end }}
    {{- if .Values.redis.tls.caSecret }}
    - parameter: ca
      name: {{ .Values.redis.tls.caSecret }}
      key: {{ .Values.redis.tls.caKey }}
    {{- end }}
{{- end }}
{{- range $m := .Values.models }}
{{- if ne $mode "none" }}
{{- $w := include "wavediff.workerConfig" (dict "root" $root "model" $m) | fromYaml }}
{{- $name := include "wavediff.workerName" (dict "root" $root "name" $m.name) }}
{{- /* The stream and group the worker reads: worker/protocol.py Keys(ns).stream(model) and GROUP. */}}
{{- $stream := printf "%s:jobs:%s" $root.Values.queueNamespace $m.name }}
{{- if lt (int $w.maxReplicas) (int $w.minReplicas) }}{{ fail (printf "model %s: maxReplicas < minReplicas" $m.name) }}{{ end }}
---
{{- if eq $mode "keda" }}
# Two views of the model's stream, and KEDA (through the HPA it makes) runs the larger of the two:
#  - lag: jobs queued and not yet delivered to any worker (XINFO GROUPS lag, Redis >= 7; before the group
#    exists, the stream's length). Any lag activates the Deployment from zero.
#  - pending: jobs delivered to workers and not acknowledged (running or batched). While any is pending the
#    Deployment stays active, so KEDA never scales to zero under a running job.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: {{ $name }}
  labels:
    {{- include "wavediff.metaLabels" $root | nindent 4 }}
    {{- include "wavediff.selector" (dict "root" $root "component" "worker" "model" $m.name) | nindent 4 }}
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: {{ $name }}
  minReplicaCount: {{ $w.minReplicas }}
  maxReplicaCount: {{ $w.maxReplicas }}
  pollingInterval: {{ $root.Values.autoscaling.pollingIntervalSeconds }}
  cooldownPeriod: {{ $root.Values.autoscaling.cooldownSeconds }}
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        scaleDown:
          stabilizationWindowSeconds: {{ $root.Values.autoscaling.scaleDownStabilizationSeconds }}
  triggers:
    {{- range $trigger := list "lag" "pending" }}
    - type: redis-streams
      name: {{ $trigger }}
      metadata:
        address: {{ include "wavediff.redisAddress" $root | quote }}
        databaseIndex: {{ include "wavediff.redisDatabase" $root | quote }}
        stream: {{ $stream | quote }}
        consumerGroup: workers
        {{- if eq $trigger "lag" }}
        lagCount: {{ $w.queuedPerWorker | quote }}
        {{- else }}
        pendingEntriesCount: {{ $w.heldPerWorker | quote }}
        {{- end }}
        activationLagCount: "0"
        {{- if include "wavediff.redisTLS" $root }}
        enableTLS: "true"
        {{- end }}
        {{- with $root.Values.redis.username }}
        username: {{ . | quote }}
        {{- end }}
      {{- if or $auth $root.Values.redis.tls.caSecret }}
      authenticationRef:
        name: {{ $fullname }}-redis
      {{- end }}
    {{- end }}
{{- else }}
# The same two signals from Prometheus (the API's /metrics, through prometheus-adapter's external metrics):
# jobs queued per model, and jobs held by its workers. An HPA cannot scale to zero: at least one worker.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: {{ $name }}
  labels:
    {{- include "wavediff.metaLabels" $root | nindent 4 }}
    {{- include "wavediff.selector" (dict "root" $root "component" "worker" "model" $m.name) | nindent 4 }}
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: {{ $name }}
  minReplicas: {{ max 1 (int $w.minReplicas) }}
  maxReplicas: {{ $w.maxReplicas }}
  metrics:
    - type: External
      external:
        metric:
          name: {{ $root.Values.autoscaling.hpa.queueDepthMetric }}
          selector:
            matchLabels:
              model: {{ $m.name | quote }}
        target:
          type: AverageValue
          averageValue: {{ $w.queuedPerWorker | quote }}
    - type: External
      external:
        metric:
          name: {{ $root.Values.autoscaling.hpa.inFlightMetric }}
          selector:
            matchLabels:
              model: {{ $m.name | quote }}
        target:
          type: AverageValue
          averageValue: {{ $w.heldPerWorker | quote }}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: {{ $root.Values.autoscaling.scaleDownStabilizationSeconds }}
{{- end }}
{{- end }}
{{- end }}
