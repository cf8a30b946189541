{{- $root := . -}}
{{- $mode := include "wavediff.autoscalingMode" . -}}
{{- range $m := .Values.models }}
{{- $w := include "wavediff.workerConfig" (dict "root" $root "model" $m) | fromYaml }}
{{- $name := include "wavediff.workerName" (dict "root" $root "name" $m.name) }}
{{- $selector := include "wavediff.selector" (dict "root" $root "component" "worker" "model" $m.name) }}
{{- $gpu := gt (int $w.gpu) 0 }}
{{- $image := $root.Values.image }}
{{- if $gpu }}{{ $image = merge (deepCopy $w.gpuImage) $image }}{{ end }}
{{- $image = merge (deepCopy ($w.image | default dict)) $image }}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $name }}
  labels:
    {{- include "wavediff.metaLabels" $root | nindent 4 }}
    {{- $selector | nindent 4 }}
spec:
  {{- if eq $mode "none" }}
  replicas: {{ $w.replicas }}
  {{- end }}
  selector:
    matchLabels:
      {{- $selector | nindent 6 }}
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # a GPU worker waits for its GPU to be free; a CPU one starts beside the old one, so no gap in service
      maxSurge: {{ ternary 0 1 $gpu }}
      maxUnavailable: {{ ternary 1 0 $gpu }}
  template:
    metadata:
      labels:
        {{- include "wavediff.metaLabels" $root | nindent 8 }}
        {{- $selector | nindent 8 }}
      {{- with $w.podAnnotations }}
      annotations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
    spec:
      {{- with $root.Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- include "wavediff.podSecurity" $root | nindent 8 }}
      # SIGTERM: the worker stops taking jobs, lets its batch run --drain-timeout seconds, then hands it back.
      terminationGracePeriodSeconds: {{ add (int $w.drainTimeoutSeconds) (int $w.drainMarginSeconds) }}
      containers:
        - name: worker
          image: "{{ $image.repository }}:{{ $image.tag }}"
          imagePullPolicy: {{ $image.pullPolicy }}
          args:
            - wavediff
            - worker
            - --model
            - {{ $w.model | quote }}
            - --device
            - {{ ternary "cuda" "cpu" $gpu }}
            - --threads
            - {{ $w.threads | quote }}
            - --max-batch
            - {{ $w.maxBatch | quote }}
            - --drain-timeout
            - {{ $w.drainTimeoutSeconds | quote }}
            - --heartbeat-file
            - /tmp/wavediff-worker.alive
            {{- range $w.extraArgs }}
            - {{ . | quote }}
            {{- end }}
          env:
            {{- include "wavediff.redisEnv" $root | nindent 12 }}
            {{- with $w.extraEnv }}
            {{- toYaml . | nindent 12 }}
            {{- end }}
          # The heartbeat file is rewritten every heartbeat (2 s) while Redis answers, with the worker's state:
          # alive while it is fresh, ready once it says the model is loaded (rolling updates wait for that).
          readinessProbe:
            exec:
              command: ["python3", "-c", "import os, sys, time; p = '/tmp/wavediff-worker.alive'; sys.exit(not (os.path.exists(p) and time.time() - os.path.getmtime(p) < 30 and open(p).read() == 'ready'))"]
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec:
              command: ["python3", "-c", "import os, sys, time; sys.exit(time.time() - os.path.getmtime('/tmp/wavediff-worker.alive') > 30)"]
            initialDelaySeconds: 30
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            {{- $resources := deepCopy $w.resources }}
            {{- if $gpu }}
            {{- $limits := $resources.limits | default dict }}
            {{- $_ := set $limits $w.gpuResourceName (int $w.gpu) }}
            {{- $_ := set $resources "limits" $limits }}
            {{- end }}
            {{- toYaml $resources | nindent 12 }}
          securityContext:
            {{- include "wavediff.containerSecurity" $root | nindent 12 }}
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            {{- include "wavediff.redisCaMount" $root | nindent 12 }}
      volumes:
        - name: tmp
          emptyDir: {}
        {{- include "wavediff.redisCaVolume" $root | nindent 8 }}
      {{- $nodeSelector := $w.nodeSelector | default dict }}
      {{- if $gpu }}{{ $nodeSelector = merge (deepCopy $nodeSelector) $w.gpuNodeSelector }}{{ end }}
      {{- with $nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- $tolerations := $w.tolerations | default list }}
      {{- if $gpu }}{{ $tolerations = concat $tolerations $w.gpuTolerations }}{{ end }}
      {{- with $tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with $w.affinity }}
      affinity:
        {{- toYaml . | nindent 8 }}
      {{- end }}
{{- with $w.podDisruptionBudget }}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: {{ $name }}
  labels:
    {{- include "wavediff.metaLabels" $root | nindent 4 }}
    {{- $selector | nindent 4 }}
spec:
  {{- toYaml . | nindent 2 }}
  selector:
    matchLabels:
      {{- $selector | nindent 6 }}
{{- end }}
{{- end }}
